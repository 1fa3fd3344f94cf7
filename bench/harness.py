"""The benchmark harness: timing with medians, optional peers, ratios, and RESULTS.md (latest run of each).

A benchmark is a module ``bench/bench_NAME.py`` with a function ``run(quick: bool) -> list[Measurement]``. For each
case it times mks and every peer that imports, in the same process and run. Peers that are missing are skipped
with a note, never an error.
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import gc
import importlib
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

RESULTS = Path(__file__).with_name("RESULTS.md")


@dataclasses.dataclass
class Measurement:
    """One implementation's timing on one case."""

    case: str
    impl: str
    median_s: float | None
    runs: int = 0
    note: str = ""
    is_mks: bool = False


def time_median(fn: Callable[[], object], *, repeat: int = 5, warmup: int = 1) -> tuple[float, int]:
    """Median wall time of ``fn()`` over ``repeat`` runs after ``warmup`` untimed runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        gc.collect()
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), repeat


def measure(case: str, impl: str, fn: Callable[[], object] | None, *, repeat: int = 5, warmup: int = 1,
            is_mks: bool = False, note: str = "") -> Measurement:
    """Time one implementation; ``fn=None`` records a skipped peer with ``note``."""
    if fn is None:
        return Measurement(case, impl, None, 0, note or "skipped", is_mks)
    median, runs = time_median(fn, repeat=repeat, warmup=warmup)
    return Measurement(case, impl, median, runs, note, is_mks)


def optional_import(name: str):
    """Import a peer library, or return None when it is not installed."""
    try:
        return importlib.import_module(name)
    except Exception:  # a broken optional peer must not stop the benchmark
        return None


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = ""
    try:
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kb / 2**20:.0f} GiB"
    except (OSError, ValueError, IndexError):
        pass
    return f"{cpu}, {os.cpu_count()} cores{mem}, Python {platform.python_version()}"


def format_table(rows: list[Measurement]) -> str:
    """A Markdown table: each row's median and, per case, the mks/peer ratio (below 1 means mks is faster)."""
    lines = ["| case | implementation | median | mks / this |", "|---|---|---:|---:|"]
    by_case: dict[str, list[Measurement]] = {}
    for r in rows:
        by_case.setdefault(r.case, []).append(r)
    for case, items in by_case.items():
        mks_times = [r.median_s for r in items if r.is_mks and r.median_s is not None]
        ref = min(mks_times) if mks_times else None
        for r in items:
            if r.median_s is None:
                lines.append(f"| {case} | {r.impl} | — | {r.note} |")
                continue
            ratio = "" if r.is_mks or ref is None else f"{ref / r.median_s:.2f}"
            extra = f" ({r.note})" if r.note else ""
            lines.append(f"| {case} | {r.impl}{extra} | {_fmt_s(r.median_s)} | {ratio} |")
    return "\n".join(lines)


def _fmt_s(s: float) -> str:
    if s < 1e-3:
        return f"{s * 1e6:.1f} µs"
    if s < 1:
        return f"{s * 1e3:.1f} ms"
    return f"{s:.2f} s"


def threads() -> str:
    """The threads a benchmark may use: the CPUs this process may run on and the thread-pool settings."""
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count() or 1
    limits = [f"{k}={os.environ[k]}" for k in ("OMP_NUM_THREADS", "NUMBA_NUM_THREADS", "OPENBLAS_NUM_THREADS")
              if k in os.environ]
    return f"{usable} usable CPUs" + (f" ({', '.join(limits)})" if limits else "")


def _revision() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


HEADER = ("# Benchmark results\n\nThe latest run of each benchmark, one section each, written by "
          "`python -m bench NAME` or, every benchmark in one run, `python -m bench all` (a new run replaces its "
          "benchmark's section; git keeps the history). Medians of repeated runs in one process, peers in the "
          "same run.\n")


def split_sections(text: str) -> tuple[str, list[tuple[str, str]]]:
    """The text before the first ``## `` heading, and ``(benchmark name, section text)`` for each section."""
    head, sections = [], []
    for line in text.splitlines(keepends=True):
        if line.startswith("## "):
            name = line[3:].split(" — ")[0].strip()
            sections.append((name, [line]))
        elif sections:
            sections[-1][1].append(line)
        else:
            head.append(line)
    return "".join(head), [(n, "".join(lines).rstrip("\n") + "\n") for n, lines in sections]


def replace_section(text: str, name: str, section: str) -> str:
    """``text`` with the section of benchmark ``name`` replaced by ``section`` (appended when new).

    Only the latest section of each benchmark is kept: older copies of ``name`` are dropped, and the new one takes
    the place of the first.
    """
    head, sections = split_sections(text)
    out, placed = [], False
    for n, body in sections:
        if n != name:
            out.append(body)
        elif not placed:
            out.append(section)
            placed = True
    if not placed:
        out.append(section)
    return (head.rstrip("\n") + "\n\n" if head.strip() else HEADER + "\n") + "\n".join(out)


def collapse(text: str) -> str:
    """Keep only the last section of each benchmark, at the place of its first section."""
    head, sections = split_sections(text)
    latest = dict(sections)
    order = list(dict.fromkeys(n for n, _ in sections))
    return (head.rstrip("\n") + "\n\n" if head.strip() else HEADER + "\n") + "\n".join(latest[n] for n in order)


def record(name: str, rows: list[Measurement], *, command: str, notes: list[str] = (), path: Path = RESULTS) -> str:
    """Write benchmark ``name``'s section (machine, threads, revision, command, table) into RESULTS.md.

    The section replaces the benchmark's previous one, so the file holds the latest run of each benchmark.
    Returns the table.
    """
    table = format_table(rows)
    stamp = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
    rev = _revision()
    section = [f"## {name} — {stamp}", "", f"- machine: {machine()}", f"- threads: {threads()}",
               f"- revision: {rev or 'unknown'}", f"- command: `{command}`"]
    if os.environ.get("MKS_BENCH_ALL"):
        section.append(f"- run: part of `python -m bench all`, started {os.environ['MKS_BENCH_ALL']}")
    section += [f"- {n}" for n in notes]
    section += ["", table, ""]
    text = path.read_text() if path.exists() else HEADER
    path.write_text(replace_section(text, name, "\n".join(section)))
    return table


def command_line() -> str:
    return "python -m bench " + " ".join(sys.argv[1:])
