"""bench/RESULTS.md holds the latest section of each benchmark, with machine, threads and revision."""
from __future__ import annotations

from bench import harness
from bench.harness import Measurement


def test_record_replaces_the_section_of_its_benchmark_in_place(tmp_path):
    path = tmp_path / "RESULTS.md"
    rows = [Measurement("case", "mks", 0.5, 3, is_mks=True)]
    harness.record("alpha", rows, command="python -m bench alpha", path=path)
    harness.record("beta", rows, command="python -m bench beta", path=path)
    harness.record("alpha", [Measurement("case", "mks", 0.25, 3, is_mks=True)], command="again", path=path)
    text = path.read_text()
    assert text.count("## alpha") == 1 and text.count("## beta") == 1
    assert text.index("## alpha") < text.index("## beta")  # kept in its place
    assert "250.0 ms" in text and "500.0 ms" in text.split("## beta")[1] and "again" in text
    section = text.split("## alpha")[1].split("## beta")[0]
    assert "- machine:" in section and "- threads:" in section and "- revision:" in section


def test_collapse_keeps_the_last_copy_of_each_benchmark():
    log = ("# Benchmark results\n\nintro\n\n## a — 1\n\nold a\n\n## b — 2\n\nonly b\n\n## a — 3\n\nnew a\n")
    out = harness.collapse(log)
    assert out.count("## a") == 1 and "new a" in out and "old a" not in out and "only b" in out
    assert out.index("## a") < out.index("## b")


def test_the_results_file_holds_one_section_per_benchmark():
    _, sections = harness.split_sections(harness.RESULTS.read_text())
    names = [n for n, _ in sections]
    assert len(names) == len(set(names)), names


def test_a_section_written_by_bench_all_says_so(tmp_path, monkeypatch):
    path = tmp_path / "RESULTS.md"
    rows = [Measurement("case", "mks", 0.5, 3, is_mks=True)]
    harness.record("alpha", rows, command="python -m bench alpha", path=path)
    assert "- run:" not in path.read_text()
    monkeypatch.setenv("MKS_BENCH_ALL", "2026-12-17 02:16")
    harness.record("alpha", rows, command="python -m bench alpha", path=path)
    assert "- run: part of `python -m bench all`, started 2026-12-17 02:16" in path.read_text()


def test_bench_all_runs_each_benchmark_in_its_own_process_and_reports_failures(monkeypatch, capsys):
    import subprocess
    import types

    import bench.__main__ as cli

    calls = []

    def fake_call(cmd, cwd, env):
        calls.append((cmd[-1], env["MKS_BENCH_ALL"]))
        return 1 if cmd[-1] == "b" else 0

    monkeypatch.setattr(subprocess, "call", fake_call)
    code = cli.run_all(["a", "b", "c"], types.SimpleNamespace(quick=False, no_record=False, profile=False))
    assert code == 1 and [n for n, _ in calls] == ["a", "b", "c"] and len({s for _, s in calls}) == 1
    assert "failed: b" in capsys.readouterr().err
