"""Running a sweep: chunks of runs flown by a batch backend, one Parquet file per chunk.

OUT/sweep.json names the sweep (its SWEEP.yaml and base scenario's sha256, the code version,
the run and chunk counts); OUT/chunks/chunk-NNNNN.parquet holds a chunk's rows once it is
complete (written to a temporary name and renamed, so a killed sweep leaves no half chunk);
OUT/runs.parquet is every row, one per run, in run order. A rerun into the same OUT skips the
complete chunks; it refuses when SWEEP.yaml, the base scenario or the code version changed.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import multiprocessing
import os
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent import futures as cf
from importlib import import_module
from pathlib import Path
from typing import Any

from companion.analysis.metrics import compute_metrics
from sim.errors import SimError
from sim.suite.measure import run_measures
from sim.sweep.spec import Run, Sweep
from sim.world.batch import BatchBackend
from sim.world.scenario import Scenario
from sim.world.simulator import SimulationResult

BACKENDS = {"numpy": "sim.world.batch:numpy_backend", "numba": "sim.world.batch:numba_backend"}
"""Backend name -> ``module:function`` (a ``BatchBackend``); ``--backend`` also takes a
``module:function`` path, so another backend plugs in without a change here. "auto" (the
default) is "numba" where the compiled kernel is available, else "numpy"."""


def resolve_backend(name: str) -> str:
    """"auto" -> "numba" or "numpy" (what this machine runs); any other name as given."""
    if name != "auto":
        return name
    from companion import guidance_fast  # noqa: PLC0415

    return "numba" if guidance_fast.available() else "numpy"

Progress = Callable[[float], None]
MANIFEST = "sweep.json"
TABLE = "runs.parquet"
_ROOT = Path(__file__).resolve().parent.parent.parent


class SweepRefusedError(SimError):
    """OUT holds another sweep (or other files): one line saying which."""


def code_version() -> str:
    """sha256 (12 hex digits) of the project's Python sources (companion/ and sim/): what a
    row's figures depend on, whether or not the tree is a git checkout."""
    h = hashlib.sha256()
    for package in ("companion", "sim"):
        for path in sorted((_ROOT / package).rglob("*.py")):
            h.update(str(path.relative_to(_ROOT)).encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()[:12]


def load_backend(name: str) -> BatchBackend:
    name = resolve_backend(name)
    target = BACKENDS.get(name, name)
    module, sep, attr = target.partition(":")
    if not sep:
        raise ValueError(f"unknown backend {name!r} (known: {', '.join(BACKENDS)}, "
                         "or module:function)")
    fn: BatchBackend = getattr(import_module(module), attr)
    return fn


def run_row(sweep: Sweep, run: Run, scn: Scenario, result: SimulationResult, code: str,
            backend: str) -> dict[str, Any]:
    """One run's row: who it is (index, seed, resolved axis values, the --set edits that
    make it), the suite's measured columns and the code version."""
    resolved = scn.resolved(result.start_headings_rad)
    metrics = compute_metrics(result.trajectory, resolved)
    report = result.guidance_report()
    if report:
        metrics["guidance"] = report
    measured = run_measures(scn, result.trajectory, resolved, metrics, report)
    return {
        "run": run.index, "seed": run.seed, "sweep": sweep.name, "code_version": code,
        "backend": backend, **{f"param:{k}": v for k, v in run.params.items()},
        "set": list(run.sets),
        "phase_settle_s": metrics["fleet"]["phase_settle_time_s"],
        **measured,
        "success": measured["paper"] == "PASS",
    }


def chunk_rows(sweep: Sweep, runs: Sequence[Run], code: str, backend: str = "auto",
               progress: Progress | None = None) -> list[dict[str, Any]]:
    """Fly one chunk of runs as one batch and measure them (a Dask task: picklable
    arguments, rows out). ``progress`` gets the chunk's fraction done: the flying as its
    first half (when the backend takes a ``progress`` argument), the measuring as the second."""
    scenarios = [sweep.scenario(r) for r in runs]
    fly = load_backend(backend)
    if progress is not None and "progress" in inspect.signature(fly).parameters:
        results = fly(scenarios, progress=lambda f: progress(0.5 * f))  # type: ignore[call-arg]
    else:
        results = fly(scenarios)
    rows = []
    for i, (r, s, res) in enumerate(zip(runs, scenarios, results, strict=True)):
        rows.append(run_row(sweep, r, s, res, code, backend))
        if progress is not None:
            progress(0.5 + 0.5 * (i + 1) / len(runs))
    return rows


def chunks_of(runs: Sequence[Run], size: int) -> list[list[Run]]:
    return [list(runs[i:i + size]) for i in range(0, len(runs), size)]


def chunk_path(out: Path, index: int) -> Path:
    return out / "chunks" / f"chunk-{index:05d}.parquet"


def prepare_out(out: Path, sweep: Sweep, code: str, chunks: int, runs: int, *,
                force: bool) -> list[int]:
    """Check or write OUT/sweep.json; the chunk indices still to fly. Raises SweepRefusedError."""
    manifest = {"sweep": sweep.name, "source": sweep.source, "sweep_sha256": sweep.sha256,
                "code_version": code, "runs": runs, "chunks": chunks,
                "chunk_runs": sweep.config.chunk_runs}
    path = out / MANIFEST
    if force and out.exists():
        for old in sorted(out.rglob("*"), reverse=True):
            if old.is_file() or old.is_symlink():
                old.unlink()
            else:
                old.rmdir()
    if path.is_file():
        held = json.loads(path.read_text(encoding="utf-8"))
        if held.get("sweep_sha256") != sweep.sha256:
            raise SweepRefusedError(f"{out} holds a sweep of another SWEEP.yaml or base scenario "
                               f"({held.get('source')}): they changed since; use a new --out "
                               "or --force to start over")
        if held.get("code_version") != code:
            raise SweepRefusedError(f"{out} was swept by code version {held.get('code_version')}, "
                               f"this is {code}: use a new --out or --force to start over")
    elif out.exists() and any(out.iterdir()):
        raise SweepRefusedError(f"{out} holds other files (no {MANIFEST}): use a new --out or "
                           "--force to clear it")
    (out / "chunks").mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    return [i for i in range(chunks) if not chunk_path(out, i).is_file()]


def write_chunk(out: Path, index: int, rows: list[dict[str, Any]]) -> Path:
    import pyarrow as pa  # noqa: PLC0415 (the sweep extra: only when a sweep writes)
    import pyarrow.parquet as pq  # noqa: PLC0415
    path = chunk_path(out, index)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    pq.write_table(pa.Table.from_pylist(rows), tmp)
    os.replace(tmp, path)
    return path


def read_rows(paths: Iterable[Path]) -> list[dict[str, Any]]:
    import pyarrow.parquet as pq  # noqa: PLC0415
    rows: list[dict[str, Any]] = []
    for p in paths:
        rows.extend(pq.read_table(p).to_pylist())
    return rows


def write_table(out: Path, chunks: int) -> tuple[Path, list[dict[str, Any]]]:
    """OUT/runs.parquet from the chunk files, in run order."""
    import pyarrow as pa  # noqa: PLC0415 (the sweep extra: only when a sweep writes)
    import pyarrow.parquet as pq  # noqa: PLC0415
    rows = read_rows(chunk_path(out, i) for i in range(chunks))
    rows.sort(key=lambda r: r["run"])
    path = out / TABLE
    tmp = path.with_suffix(".tmp")
    pq.write_table(pa.Table.from_pylist(rows), tmp)
    os.replace(tmp, path)
    return path, rows


def _scaled(progress: Progress | None, start: int, size: int, total: int) -> Progress | None:
    """A chunk's progress (0-1) as the sweep's: runs start..start + size of total."""
    if progress is None:
        return None
    report = progress
    return lambda f: report((start + f * size) / max(total, 1))


def _plan(sweep: Sweep, out: Path, chunk_runs: int | None, force: bool,
          progress: Progress | None) -> tuple[str, list[Run], list[list[Run]], list[int], int]:
    """Both runners' start: the code version, the runs and their chunks, the chunks still to
    fly (prepare_out: resume or refuse) and the runs already done (reported as progress)."""
    code = code_version()
    runs = sweep.runs()
    chunks = chunks_of(runs, chunk_runs or sweep.config.chunk_runs)
    todo = prepare_out(out, sweep, code, len(chunks), len(runs), force=force)
    done = len(runs) - sum(len(chunks[i]) for i in todo)
    if progress is not None:
        progress(done / len(runs))
    return code, runs, chunks, todo, done


def run_local(sweep: Sweep, out: Path, *, backend: str = "auto", force: bool = False,
              progress: Progress | None = None, chunk_runs: int | None = None,
              jobs: int | None = None) -> dict[str, Any]:
    """The sweep on this machine: chunk after chunk in this process (``jobs`` 1), or spread
    over ``jobs`` worker processes (default: one per core), forked after the kernels are
    loaded so that no worker compiles or loads them again; returns a summary."""
    t0 = time.perf_counter()
    backend = resolve_backend(backend)
    code, runs, chunks, todo, done = _plan(sweep, out, chunk_runs, force, progress)
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo)))
    if jobs == 1:
        for i in todo:
            within = _scaled(progress, done, len(chunks[i]), len(runs))
            write_chunk(out, i, chunk_rows(sweep, chunks[i], code, backend, within))
            done += len(chunks[i])
            if progress is not None:
                progress(done / len(runs))
    else:
        if backend == "numba":
            from sim.world.warm import warm  # noqa: PLC0415 (numba only here)

            warm(parallel=False)  # (no thread pool in a process about to fork)
        ctx = multiprocessing.get_context("fork")
        with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            pending = {pool.submit(chunk_rows, sweep, chunks[i], code, backend): i
                       for i in todo}
            for future in cf.as_completed(pending):
                i = pending[future]
                write_chunk(out, i, future.result())
                done += len(chunks[i])
                if progress is not None:
                    progress(done / len(runs))
    path, rows = write_table(out, len(chunks))
    return {"table": path, "rows": rows, "runs": len(runs), "chunks": len(chunks),
            "flown_chunks": len(todo), "wall_s": time.perf_counter() - t0, "code": code,
            "backend": backend, "jobs": jobs}


def run_dask(sweep: Sweep, out: Path, *, scheduler: str | None = None, workers: int = 2,
             backend: str = "auto", force: bool = False, progress: Progress | None = None,
             chunk_runs: int | None = None, client: Any = None,
             on_chunk: Callable[[int], None] | None = None) -> dict[str, Any]:
    """The sweep on a Dask cluster: each chunk one task; the rows come back here and are
    written as each chunk completes (so a chunk is written once however often a lost worker
    made the scheduler run it). ``scheduler``: tcp://HOST:PORT, or None for a LocalCluster of
    ``workers`` processes; ``client``: an existing dask.distributed Client (tests)."""
    from dask.distributed import Client, LocalCluster, as_completed  # noqa: PLC0415

    t0 = time.perf_counter()
    backend = resolve_backend(backend)  # here: the workers run what this machine chose
    code, runs, chunks, todo, done = _plan(sweep, out, chunk_runs, force, progress)
    cluster = None
    own = client is None
    if own:
        if scheduler is None:
            cluster = LocalCluster(  # type: ignore[no-untyped-call]
                n_workers=workers, threads_per_worker=1, processes=True,
                dashboard_address=None)
            client = Client(cluster)  # type: ignore[no-untyped-call]
        else:
            client = Client(scheduler)  # type: ignore[no-untyped-call]
    try:
        futures = {client.submit(chunk_rows, sweep, chunks[i], code, backend,
                                 key=f"sweep-{sweep.sha256[:10]}-{code}-chunk-{i}",
                                 retries=2): i for i in todo}
        written: set[int] = set()
        for future in as_completed(futures):  # type: ignore[no-untyped-call]
            i = futures[future]
            rows = future.result()
            if i in written:
                continue
            write_chunk(out, i, rows)
            written.add(i)
            done += len(chunks[i])
            if on_chunk is not None:
                on_chunk(i)
            if progress is not None:
                progress(done / len(runs))
    finally:
        if own:
            client.close()
            if cluster is not None:
                cluster.close()
    path, rows = write_table(out, len(chunks))
    return {"table": path, "rows": rows, "runs": len(runs), "chunks": len(chunks),
            "flown_chunks": len(todo), "wall_s": time.perf_counter() - t0, "code": code}
