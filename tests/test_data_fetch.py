"""``mks data fetch``: files from a local mirror or pinned URL, kept only with the registry's sha256."""
from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mks.cli import main
from mks.data.fetch import fetch, resolve_names
from mks.data.registry import REGISTRY
from mks.errors import InputError

REPO_DATA = Path(__file__).parent / "data"
SOME = ["pcl/bun4.pcd", "pcl/milk.pcd"]


@pytest.fixture
def mirror(tmp_path, monkeypatch):
    root = tmp_path / "mirror"
    for name in SOME:
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(REPO_DATA / name, root / name)
    monkeypatch.setenv("MKS_DATA_MIRROR", str(root))
    monkeypatch.setenv("MKS_DATA_DIR", str(tmp_path / "cache"))
    return root


def _sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def test_files_kept_in_the_repository_match_the_registry():
    kept = [p for p in REPO_DATA.rglob("*") if p.is_file() and p.relative_to(REPO_DATA).as_posix() in REGISTRY]
    assert len(kept) >= 8
    for p in kept:
        assert _sha(p) == REGISTRY[p.relative_to(REPO_DATA).as_posix()][0], p


def test_every_pinned_url_is_a_raw_file_at_a_fixed_commit():
    for name, (sha, size, url) in REGISTRY.items():
        assert len(sha) == 64 and size > 0
        if url is not None:
            parts = url.split("/")
            assert url.startswith("https://raw.githubusercontent.com/") and len(parts[5]) == 40, url
            assert parts[-1] == name.rsplit("/", 1)[-1]


def test_fetch_from_a_mirror_folder_then_from_the_cache(mirror, tmp_path, capsys):
    assert main(["data", "fetch", *SOME]) == 0
    assert "2 fetched, 0 already cached" in capsys.readouterr().out
    for name in SOME:
        assert _sha(tmp_path / "cache" / name) == REGISTRY[name][0]
    assert main(["data", "fetch", "milk.pcd"]) == 0
    assert "0 fetched, 1 already cached" in capsys.readouterr().out


def test_fetch_from_a_file_url(mirror, monkeypatch, tmp_path):
    monkeypatch.setenv("MKS_DATA_MIRROR", mirror.as_uri())
    [path] = fetch(["pcl/bun4.pcd"])
    assert path == tmp_path / "cache" / "pcl" / "bun4.pcd" and _sha(path) == REGISTRY["pcl/bun4.pcd"][0]


def test_sha256_mismatch_is_one_line_and_nothing_is_kept(mirror, tmp_path, capsys):
    (mirror / "pcl" / "milk.pcd").write_bytes(b"not the milk carton\n")
    assert main(["data", "fetch", "pcl/milk.pcd"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "sha256" in err and REGISTRY["pcl/milk.pcd"][0] in err
    assert not (tmp_path / "cache" / "pcl" / "milk.pcd").exists()


def test_file_missing_from_the_mirror(mirror):
    with pytest.raises(InputError, match="not in the mirror"):
        fetch(["pcl/sac_plane_test.pcd"])


def test_no_pinned_url_and_no_mirror_says_how(monkeypatch, tmp_path):
    monkeypatch.delenv("MKS_DATA_MIRROR", raising=False)
    monkeypatch.setenv("MKS_DATA_DIR", str(tmp_path))
    name = next(n for n, (_, _, url) in REGISTRY.items() if url is None)
    with pytest.raises(InputError, match="MKS_DATA_MIRROR"):
        fetch([name])


def test_names_resolve_to_files_folders_and_unique_file_names():
    assert resolve_names(["pcl/milk.pcd"]) == ["pcl/milk.pcd"]
    assert resolve_names(["milk.pcd"]) == ["pcl/milk.pcd"]
    assert resolve_names(["terrain"]) == sorted(n for n in REGISTRY if n.startswith("terrain/"))
    assert resolve_names([]) == sorted(REGISTRY)
    with pytest.raises(InputError, match="mks data list"):
        resolve_names(["no-such-set"])


def test_missing_data_is_summarised_on_one_line(tmp_path):
    """A run without the data ends with one line naming how many tests were left out and how to get it."""
    shutil.copyfile(Path(__file__).with_name("conftest.py"), tmp_path / "conftest.py")
    (tmp_path / "test_needs_data.py").write_text(
        "def test_a(shared_data):\n    open(shared_data / 'nowhere' / 'a.pcd')\n\n"
        "def test_b(shared_data):\n    (shared_data / 'nowhere' / 'b.pcd').read_bytes()\n\n"
        "def test_c():\n    pass\n")
    env = {"MKS_SHARED_DATA": str(tmp_path / "absent"), "MKS_DATA_DIR": str(tmp_path / "absent"),
           "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
                         capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120).stdout
    lines = [line for line in out.splitlines() if "test(s) skipped: real test data not found" in line]
    assert len(lines) == 1 and lines[0].startswith("2 test(s)") and "mks data fetch" in lines[0], out
