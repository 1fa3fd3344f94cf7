"""Side-by-side work: results in input order, exceptions as from the plain loop, and the users of thread_map
(segment descriptors) giving the same arrays on one thread and on two."""
from __future__ import annotations

import numpy as np
import pytest

from mks.concurrency import thread_map
from mks.models.descriptors import describe_many


def test_thread_map_keeps_order_and_raises_the_first_error():
    assert thread_map(lambda x: x * x, range(20), threads=2) == [x * x for x in range(20)]
    assert thread_map(lambda x: x, [], threads=2) == []

    def boom(x):
        if x in (3, 7):
            raise ValueError(f"bad {x}")
        return x

    with pytest.raises(ValueError, match="bad 3"):
        thread_map(boom, range(10), threads=2)


@pytest.mark.parametrize("descriptor", ["ppf", "esf"])
def test_describe_many_does_not_depend_on_threads(descriptor):
    rng = np.random.default_rng(0)
    clouds = [rng.normal(size=(300 + 50 * k, 3)) * [0.1, 0.05, 0.02] for k in range(5)]
    np.testing.assert_array_equal(describe_many(clouds, descriptor, threads=1),
                                  describe_many(clouds, descriptor, threads=2))
