"""The detector's ``verify=`` option and its best rejected hypothesis, in the library and in ``mks detect``.

Oracles: PCL's milk carton, whose pose in its organized Kinect scene is the identity (data README), and PCL's
T(bun0 -> bun4); an independent :class:`OcclusionScorer` call on the reported pose; the CLI contract of one
line and exit 0; the settings dataclasses for the help texts.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

import mks.io
from mks.cli import main
from mks.errors import ConfigError
from mks.models.ppf import MatchSettings, PPFDetector
from mks.models.ppf.detector import VERIFY_MODES
from mks.models.ppf.occlusion import OcclusionScorer
from mks.transform import rotation_angle_deg

T_BUN4_BUN0 = np.array([[0.825336, 0, -0.564642, 0.037267], [0, 1, 0, 0],
                        [0.564642, 0, 0.825336, 0.038325], [0, 0, 0, 1]])


@pytest.fixture(scope="module")
def pcl(shared_data):
    return shared_data / "pcl"


@pytest.fixture(scope="module")
def milk(pcl):
    det = PPFDetector().fit(mks.io.read(pcl / "milk.pcd"))
    return det, mks.io.read(pcl / "milk_cartoon_all_small_clorox.pcd")


@pytest.fixture(scope="module")
def bunny(pcl):
    return PPFDetector().fit(mks.io.read(pcl / "bun0.pcd")), mks.io.read(pcl / "bun4.pcd")


def test_plain_and_occlusion_on_an_organized_scene(milk):
    det, scene = milk
    plain = det.detect(scene, verify="plain")
    assert plain.verification == "plain" and len(plain.instances) == 1 and plain.instances[0].occlusion is None
    res = det.detect(scene, verify="occlusion", min_score=0.5)
    assert res.verification == "occlusion"
    best = res.instances[0]
    assert rotation_angle_deg(best.T_scene_model, np.eye(4)) < 5 and np.linalg.norm(best.T_scene_model[:3, 3]) < 0.01
    # The reported counts are those of an independent scorer on the same pose, over the scene's finite points.
    m = det.model_
    finite = scene.finite_mask()
    v = OcclusionScorer(np.asarray(scene.xyz)[finite], scene.sensor_origin).score(
        best.T_scene_model, m.dense_points, m.dense_normals,
        inlier_distance=det.match_settings.inlier_distance * m.step)
    for key in ("counted", "explained", "facing", "occluded", "violations"):
        assert best.occlusion[key] == v[key], key
    assert best.score == pytest.approx(best.occlusion["score"]) and 0 <= best.plain_score <= 1
    assert [d.score for d in res.instances] == sorted((d.score for d in res.instances), reverse=True)
    out = res.to_json()
    assert out["verification"] == "occlusion" and set(out["instances"][0]) >= {"plain_score", "occlusion"}


def test_auto_without_a_viewpoint_is_plain_and_occlusion_needs_one(bunny):
    det, scene = bunny
    res = det.detect(scene, verify="auto")
    assert res.verification == "plain" and res.instances[0].occlusion is None
    assert rotation_angle_deg(res.instances[0].T_scene_model, T_BUN4_BUN0) < 5
    with pytest.raises(ConfigError, match="needs a viewpoint"):
        det.detect(scene, verify="occlusion")
    with pytest.raises(ConfigError, match="verify must be one of"):
        det.detect(scene, verify="maybe")
    with pytest.raises(ConfigError, match="verify"):
        MatchSettings(verify="sometimes")
    # An explicit viewpoint is one of the scene's own: auto turns occlusion-aware.
    assert det.detect(scene, verify="auto", viewpoint=np.array([0.0, 0.0, 1.0])).verification == "occlusion"


def test_best_rejected_when_nothing_passes(bunny):
    det, scene = bunny
    found = det.detect(scene, verify="plain").instances[0]
    res = det.detect(scene, verify="plain", min_score=1.0)
    assert res.instances == [] and res.best_rejected is not None
    # The best rejected hypothesis is the right pose, with the score it was refused on.
    assert res.best_rejected.score < 1.0 and res.best_rejected.score == pytest.approx(found.score, abs=0.05)
    assert rotation_angle_deg(res.best_rejected.T_scene_model, T_BUN4_BUN0) < 5
    out = res.to_json()
    assert set(out["best_rejected"]) == {"score", "T_scene_model", "reason"}
    assert out["best_rejected"]["reason"] == res.best_rejected.reason == "score"
    again = det.detect(scene, verify="plain")
    assert again.best_rejected is None and "best_rejected" not in again.to_json()


def test_cli_one_line_and_best_rejected_json(pcl, capsys):
    args = ["detect", "--model", str(pcl / "bun0.pcd"), "--scene", str(pcl / "bun4.pcd"), "--min-score", "1"]
    assert main(args) == 0
    lines = capsys.readouterr().out.splitlines()
    verdict = [line for line in lines if line.startswith("no instance")]
    assert len(verdict) == 1 and not any(line.startswith("instance") for line in lines)
    assert verdict[0].startswith("no instance above 1.00; best 0.") and verdict[0].endswith("(--min-score to accept)")
    assert main(args + ["--json", "-"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["instances"] == []
    assert set(out["best_rejected"]) == {"score", "T_scene_model", "reason"} and out["best_rejected"]["score"] < 1
    assert out["best_rejected"]["reason"] == "score"
    assert main(args + ["--json", "-", "--verify", "auto"]) == 0
    assert json.loads(capsys.readouterr().out)["verification"] == "plain"


def test_cli_help_reads_the_settings_defaults(capsys):
    from mks.cli.detect import VERIFY_CHOICES
    from mks.models.ppf import ModelSettings

    assert tuple(VERIFY_CHOICES) == tuple(VERIFY_MODES)
    with pytest.raises(SystemExit):
        main(["detect", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    d = MatchSettings()
    assert f"report at most K instances ({d.instances})" in text
    assert f"({d.min_score:g} for the plain score, {d.min_occlusion_score:g} for the occlusion-aware one)" in text
    assert f"verification score ({d.verify})" in text
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"(default {ModelSettings().sampling_step:g})" in text and f"({ModelSettings().angle_bins})" in text


@pytest.mark.parametrize("reason", ["", "score", "flip", "unpinned", "ambiguous"])
def test_the_cli_line_names_why_the_best_hypothesis_was_refused(reason):
    """Only a score below the minimum is cured by --min-score; the other refusals say which test refused."""
    import types

    from mks.cli.detect import no_instance_line
    from mks.models.ppf.detector import REJECTIONS, Detection

    best = Detection(np.eye(4), 0.87, 0.8, 3, reason=reason)
    line = no_instance_line(types.SimpleNamespace(best_rejected=best), 0.5)
    if reason in ("", "score"):
        assert line == "no instance above 0.50; best 0.87 (--min-score to accept)"
    else:
        assert line == f"no instance above 0.50; best 0.87 rejected: {REJECTIONS[reason]}"
