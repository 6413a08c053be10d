"""Run methods over datasets: oracle sweeps, then the test pairs; local process pool or Ray; resumable.

Work is cut into one job per pair (every pending method on that pair, in a fixed order), so a worker reads each
cloud once. Each job runs with one thread (torch, Open3D, OpenMP) and fixed seeds, which makes the result of a
pair independent of the worker, the engine and the order: ``engine='ray'`` gives the same records as
``engine='process'``. Records are appended to ``results.jsonl`` (``calibration.jsonl`` for the sweeps) as jobs
finish; a rerun with the same settings skips the pairs already scored.
"""

from __future__ import annotations

import json
import os
import threading
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Optional, Sequence, Union

import numpy as np

from bufferx_o3d.benchmark.memory import PeakMemory
from bufferx_o3d.benchmark.methods import (
    BASELINES,
    BUFFERX_METHODS,
    MethodOptions,
    MethodSpec,
    MethodUnavailable,
    bufferx_config,
    build_method,
    parse_method,
)
from bufferx_o3d.benchmark.oracle import DEFAULT_VOXEL_GRID, choose_voxel
from bufferx_o3d.benchmark.store import RecordStore, calibration_key, result_key
from bufferx_o3d.datasets.base import PairDataset, RegistrationPair
from bufferx_o3d.metrics import score_registration

ENGINES = ("process", "ray")
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@dataclass(frozen=True)
class BenchmarkSettings:
    """Everything that decides a run's numbers (a resumed run must match) plus how it is executed."""

    methods: tuple[MethodSpec, ...]
    options: MethodOptions = MethodOptions()
    pairs_per_dataset: Optional[int] = 5
    calibration_pairs: int = 2
    voxel_grid: tuple[float, ...] = DEFAULT_VOXEL_GRID
    engine: str = "process"
    workers: int = 1
    progress: bool = True
    warmup: bool = False
    """speed measurements: one discarded registration per method and worker before timing, and every simulated set
    made before the first registration (not in the background while others are timed)"""

    def __post_init__(self) -> None:
        if not self.methods:
            raise ValueError("no methods to run")
        if self.engine not in ENGINES:
            raise ValueError(f"unknown engine {self.engine!r}; choose from {', '.join(ENGINES)}")
        if self.workers < 1:
            raise ValueError(f"workers must be at least 1, got {self.workers}")
        if self.pairs_per_dataset is not None and self.pairs_per_dataset < 1:
            raise ValueError(f"pairs_per_dataset must be at least 1 (or None: all), got {self.pairs_per_dataset}")
        if self.calibration_pairs < 0:
            raise ValueError(f"calibration_pairs must be >= 0, got {self.calibration_pairs}")
        if self.calibration_pairs < 1 and any(m.oracle for m in self.methods):
            raise ValueError("oracle methods need at least one calibration pair per dataset")
        if not self.voxel_grid or any(v <= 0 for v in self.voxel_grid):
            raise ValueError(f"voxel grid must hold positive sizes, got {self.voxel_grid}")

    def fingerprint(self) -> dict:
        """The settings a resumed run must share with the first one (methods may be added or left out)."""
        return {
            "options": asdict(self.options),
            "pairs_per_dataset": self.pairs_per_dataset,
            "calibration_pairs": self.calibration_pairs,
            "voxel_grid": list(self.voxel_grid),
        }


@dataclass(frozen=True)
class MethodRun:
    """One method on one pair: the spec and, for baselines, the voxel size."""

    spec: MethodSpec
    voxel_size: Optional[float] = None


@dataclass
class PairJob:
    """All pending method runs on one pair. The pair travels as (dataset, index) or, if made in memory, as is."""

    dataset: str
    pair_id: str
    runs: list[MethodRun]
    options: MethodOptions
    phase: str
    source: Union[tuple[PairDataset, int], RegistrationPair]
    warmup: bool = False

    def pair(self) -> RegistrationPair:
        if isinstance(self.source, RegistrationPair):
            return self.source
        dataset, index = self.source
        return dataset.load(index)


@dataclass
class BenchmarkRun:
    """What :func:`run_benchmark` leaves behind: every scored record, the oracle choices and the run's facts."""

    records: list[dict]
    oracle: dict[str, dict[str, dict]]
    meta: dict
    out: Path
    unavailable: dict[str, str] = field(default_factory=dict)


# --------------------------------------------------------------------------------------------- workers
_METHODS: dict[tuple, Any] = {}
_WARM: set = set()


def _method(run: MethodRun, options: MethodOptions) -> Any:
    key = (run.spec, run.voxel_size, options)
    if key not in _METHODS:
        _METHODS[key] = build_method(run.spec, options, run.voxel_size)
    return _METHODS[key]


def use_single_thread() -> None:
    """One thread for torch and Open3D in this process (benchmark workers; OpenMP reads its variable at start)."""
    import open3d as o3d
    import torch

    torch.set_num_threads(1)
    o3d.utility.set_max_threads(1)


def _register(method: Any, pair: RegistrationPair) -> tuple[Any, Optional[tuple[str, str]]]:
    try:
        return method.register(pair.source, pair.target), None
    except Exception as exc:  # a crash on a pair counts as a failure, with the reason kept
        return None, (f"{type(exc).__name__}: {exc}", traceback.format_exc(limit=4))


def run_method(
    pair: RegistrationPair, run: MethodRun, options: MethodOptions, phase: str = "test", warmup: bool = False
) -> dict:
    """Register ``pair`` with one method and score it; a failure inside the method is a failed pair.

    The method is built (networks loaded) before the clock starts; with ``warmup`` its first use in this process
    is a discarded run, so that one-off start-up costs stay out of the timings.
    """
    record: dict[str, Any] = {
        "phase": phase,
        "dataset": pair.dataset,
        "pair_id": pair.pair_id,
        "method": run.spec.base if phase == "calibration" else run.spec.key,
        "label": run.spec.label,
        "oracle": run.spec.oracle,
        "voxel_size": run.voxel_size,
        "criteria": pair.criteria.to_dict(),
        "T_gt": pair.T_gt.ravel().tolist(),
        "overlap": pair.meta.get("overlap"),
        "error": None,
    }
    method = _method(run, options)
    if warmup and (run, options) not in _WARM:
        _WARM.add((run, options))
        _register(method, pair)
    t0 = time.perf_counter()
    with PeakMemory() as mem:
        result, error = _register(method, pair)
    record["total_time"] = time.perf_counter() - t0
    if error is not None:
        record["error"], record["traceback"] = error
    record["peak_rss_mb"], record["peak_delta_mb"] = mem.peak_mb, mem.delta_mb
    if result is None:
        T, found, timings, details = np.eye(4), False, {}, {}
    else:
        T, found, timings, details = result.transformation, result.found, result.timings, result.details
    score = score_registration(T, pair.T_gt, pair.criteria, pair.info)
    if run.voxel_size is None and "voxel_size" in details:
        record["voxel_size"] = details["voxel_size"]
    record.update(
        found=bool(found),
        success=bool(found and score.success),
        rte=score.rte,
        rre=score.rre,
        rmse=score.rmse,
        T_est=np.asarray(T).ravel().tolist(),
        timings=timings,
        details=details,
    )
    return record


def run_job(job: PairJob) -> list[dict]:
    """Worker entry point: load the pair once, run its methods single-threaded.

    A pair that cannot be read fails every method with the reason recorded, instead of stopping the run.
    """
    use_single_thread()
    try:
        pair = job.pair()
    except (OSError, ValueError) as exc:
        return [
            {
                "phase": job.phase,
                "dataset": job.dataset,
                "pair_id": job.pair_id,
                "method": run.spec.base if job.phase == "calibration" else run.spec.key,
                "label": run.spec.label,
                "oracle": run.spec.oracle,
                "voxel_size": run.voxel_size,
                "found": False,
                "success": False,
                "rte": None,
                "rre": None,
                "rmse": None,
                "timings": {},
                "total_time": 0.0,
                "error": f"could not load the pair: {type(exc).__name__}: {exc}",
            }
            for run in job.runs
        ]
    return [run_method(pair, run, job.options, job.phase, job.warmup) for run in job.runs]


# --------------------------------------------------------------------------------------------- engines
@contextmanager
def _thread_env() -> Iterator[None]:
    """One OpenMP/BLAS thread in the workers started inside this block (read when they start)."""
    saved = {k: os.environ.get(k) for k in THREAD_VARS}
    os.environ.update({k: "1" for k in THREAD_VARS})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _machine(specs: Sequence[MethodSpec], options: MethodOptions) -> dict:
    """The CPU model and capability, and the precision each BUFFER-X method runs in here (for the report)."""
    import torch

    from bufferx_o3d.hardware import choose_precision, cpu_capability

    cap = cpu_capability()
    device = torch.device("cuda" if options.device == "cuda" else "cpu")
    precision = {
        s.key: choose_precision(bufferx_config(s.base, options).precision, device)
        for s in specs
        if s.base in BUFFERX_METHODS
    }
    return {"cpu": cap.model, "capability": cap.label, "precision": precision}


def _run_inline(jobs: Iterable[PairJob], on_done: Callable[[list[dict]], None]) -> None:
    import open3d as o3d
    import torch

    threads, o3d_threads = torch.get_num_threads(), o3d.utility.get_max_threads()
    try:
        for job in jobs:
            on_done(run_job(job))
    finally:
        torch.set_num_threads(threads)
        o3d.utility.set_max_threads(o3d_threads)


def _run_pool(jobs: Iterable[PairJob], workers: int, on_done: Callable[[list[dict]], None]) -> None:
    import multiprocessing as mp

    with _thread_env(), ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
        pending: set = set()
        for job in jobs:
            pending.add(pool.submit(run_job, job))
            if len(pending) >= 2 * workers:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in finished:
                    on_done(f.result())
        for f in wait(pending).done:
            on_done(f.result())


def _run_ray(jobs: Iterable[PairJob], workers: int, on_done: Callable[[list[dict]], None]) -> None:
    try:
        import ray
    except ImportError:
        raise ValueError("engine 'ray' needs Ray: pip install 'bufferx-o3d[ray]'") from None
    started = not ray.is_initialized()
    if started:
        ray.init(
            num_cpus=workers,
            include_dashboard=False,
            log_to_driver=False,
            runtime_env={"env_vars": {k: "1" for k in THREAD_VARS}},
        )
    try:
        remote = ray.remote(num_cpus=1)(run_job)
        pending: list = []
        for job in jobs:
            pending.append(remote.remote(job))
            if len(pending) >= 2 * workers:
                finished, pending = ray.wait(pending, num_returns=1)
                on_done(ray.get(finished[0]))
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            on_done(ray.get(finished[0]))
    finally:
        if started:
            ray.shutdown()


def execute(jobs: Iterable[PairJob], engine: str, workers: int, on_done: Callable[[list[dict]], None]) -> None:
    """Run ``jobs`` on ``engine`` with ``workers`` processes, handing each job's records to ``on_done``."""
    if engine == "ray":
        _run_ray(jobs, workers, on_done)
    elif workers == 1:
        _run_inline(jobs, on_done)
    else:
        _run_pool(jobs, workers, on_done)


# --------------------------------------------------------------------------------------------- planning
def method_unavailable(spec: MethodSpec, options: MethodOptions) -> Optional[str]:
    """Why ``spec`` cannot run here, or None (checked once, before any job)."""
    try:
        build_method(spec, options, options.default_voxel)
    except MethodUnavailable as exc:
        return str(exc)
    return None


def _job(dataset: PairDataset, index: int, runs: list[MethodRun], settings: BenchmarkSettings, phase: str) -> PairJob:
    source: Union[tuple[PairDataset, int], RegistrationPair]
    source = (dataset, index) if dataset.loads_in_worker else dataset.load(index)
    return PairJob(
        dataset.name, dataset.pair_id(index), runs, settings.options, phase, source, settings.warmup and phase == "test"
    )


class Preparer:
    """Makes datasets ready (simulated sets: generates their pairs) one after another in a background thread,
    so that the workers register the pairs of the first set while the next ones are being made."""

    def __init__(self, datasets: Sequence[PairDataset]):
        self._pending = [d for d in datasets if not d.ready]
        self._changed = threading.Condition()
        self._error: Optional[BaseException] = None
        self._thread = threading.Thread(target=self._run, name="bufferx-prepare", daemon=True)
        if self._pending:
            self._thread.start()

    def _run(self) -> None:
        for d in self._pending:
            try:
                d.prepare()
            except BaseException as exc:  # handed to the waiting thread, which raises it
                with self._changed:
                    self._error = exc
                    self._changed.notify_all()
                return
            with self._changed:
                self._changed.notify_all()

    @property
    def busy(self) -> bool:
        return self._thread.is_alive()

    def finish(self) -> None:
        """Block until every dataset is ready; re-raise a failure of the preparation."""
        if self._pending:
            self._thread.join()
        if self._error is not None:
            raise self._error

    def wait(self, timeout: float = 1.0) -> None:
        """Block until some dataset became ready (or ``timeout``); re-raise a failure of the preparation."""
        with self._changed:
            if self._error is None:
                self._changed.wait(timeout)
            if self._error is not None:
                raise self._error


def _interleave(
    datasets: Sequence[PairDataset],
    jobs_of: Callable[[PairDataset], Iterator[PairJob]],
    preparer: Optional[Preparer] = None,
) -> Iterator[PairJob]:
    """Round-robin over the datasets that are ready, so the ETA reflects the mix early on and no worker waits
    for a set that is still being made while another one has pairs to register."""
    iters = {d.name: jobs_of(d) for d in datasets}
    by_name = {d.name: d for d in datasets}
    while iters:
        ready = [n for n in iters if by_name[n].ready]
        if not ready:
            if preparer is not None and preparer.busy:
                preparer.wait()
                continue
            if preparer is not None:
                preparer.wait(0.0)  # re-raises a failed preparation
            ready = [next(iter(iters))]  # nothing prepares it in the background: make it here
        for name in ready:
            try:
                yield next(iters[name])
            except StopIteration:
                del iters[name]


def _oracle_bases(specs: Sequence[MethodSpec]) -> list[str]:
    return sorted({s.base for s in specs if s.oracle}, key=BASELINES.index)


def _calibrate(
    datasets: Sequence[PairDataset],
    calib: dict[str, PairDataset],
    specs: Sequence[MethodSpec],
    settings: BenchmarkSettings,
    out: Path,
    bar: Any,
    preparer: Optional[Preparer] = None,
) -> dict[str, dict[str, dict]]:
    """Sweep the voxel grid of every oracle baseline on each dataset's calibration pairs; choose per dataset."""
    bases = _oracle_bases(specs)
    if not bases:
        return {}
    store = RecordStore(out / "calibration.jsonl", calibration_key)
    done = store.done()
    grid = settings.voxel_grid

    def jobs_of(c: PairDataset) -> Iterator[PairJob]:  # c: a dataset's calibration set (same name)
        for i in range(len(c)):
            runs = [
                MethodRun(parse_method(b), v)
                for b in bases
                for v in grid
                if (c.name, c.pair_id(i), b, float(v)) not in done
            ]
            if runs:
                yield _job(c, i, runs, settings, "calibration")

    keys = {
        (d.name, calib[d.name].pair_id(i), b, float(v))
        for d in datasets
        for i in range(len(calib[d.name]))
        for b in bases
        for v in grid
    }
    task = bar.add_task("oracle sweep", total=len(keys), completed=len(keys & done))

    def on_done(records: list[dict]) -> None:
        store.append(records)
        bar.advance(task, len(records))

    execute(
        _interleave([calib[d.name] for d in datasets], jobs_of, preparer), settings.engine, settings.workers, on_done
    )
    records = store.load()
    oracle: dict[str, dict[str, dict]] = {}
    for d in datasets:
        ids = {calib[d.name].pair_id(i) for i in range(len(calib[d.name]))}
        for b in bases:
            rs = [
                r
                for r in records
                if r["dataset"] == d.name
                and r["method"] == b
                and r["pair_id"] in ids
                and float(r["voxel_size"]) in {float(v) for v in grid}
            ]
            oracle.setdefault(d.name, {})[b] = choose_voxel(rs)
    (out / "oracle.json").write_text(json.dumps(oracle, indent=2))
    return oracle


def _previous_sessions(out: Path, settings: BenchmarkSettings, resume: bool) -> list[dict]:
    """Check that a resumed run keeps its settings (or clear the folder); the earlier sessions' timings."""
    meta_path = out / "run.json"
    existing = [out / n for n in ("results.jsonl", "calibration.jsonl") if (out / n).exists()]
    if not resume:
        for p in existing + [out / "oracle.json", meta_path]:
            if p.exists():
                p.unlink()
        return []
    if not (existing and meta_path.is_file()):
        return []
    previous = json.loads(meta_path.read_text())
    if previous.get("settings") != json.loads(json.dumps(settings.fingerprint())):
        raise ValueError(
            f"{out} holds results of other settings ({previous.get('settings')}); "
            "use another output folder or resume=False"
        )
    return list(previous.get("sessions", []))


def run_benchmark(
    datasets: Sequence[PairDataset], settings: BenchmarkSettings, out: Union[str, Path], resume: bool = True
) -> BenchmarkRun:
    """Run ``settings.methods`` on every dataset's test pairs and write the records under ``out``.

    Oracle baselines first get their voxel size from a sweep on calibration pairs (``oracle.json``). Methods
    that cannot run here (no KISS-Matcher, no trained weights) are left out and listed in ``unavailable``.
    ``run.json`` keeps the settings and every session's wall time (a resumed run adds one).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = [d.name for d in datasets]
    if len(set(names)) != len(names):
        raise ValueError(f"dataset names repeat: {names}")
    sessions = _previous_sessions(out, settings, resume)
    unavailable = {s.key: r for s in settings.methods if (r := method_unavailable(s, settings.options))}
    specs = [s for s in settings.methods if s.key not in unavailable]
    started = time.time()
    meta = {
        "settings": settings.fingerprint(),
        "engine": settings.engine,
        "workers": settings.workers,
        "datasets": names,
        "unavailable": unavailable,
        "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "cpu_count": os.cpu_count(),
        **_machine(specs, settings.options),
        "sessions": sessions,
    }
    (out / "run.json").write_text(json.dumps(meta, indent=2))
    store = RecordStore(out / "results.jsonl", result_key)
    done = store.done()
    # Calibration pairs are held out whether or not oracle methods run, so the test pairs never depend on them.
    tests = {d.name: d.test_indices(settings.pairs_per_dataset, settings.calibration_pairs) for d in datasets}

    # Calibration sets first (the sweep runs first), then the test sets: made in the background while the
    # workers register whatever is ready.
    calib = {d.name: d.calibration_pairs(settings.calibration_pairs) for d in datasets} if _oracle_bases(specs) else {}
    preparer = Preparer(list(calib.values()) + list(datasets))
    if settings.warmup:
        # Speed mode: no set is made while registrations are timed (the simulator's ray casting takes every core,
        # which made the first sets' pairs of an uncached run several times slower). Oracle ties go by time too.
        preparer.finish()
    from bufferx_o3d.progress import progress_bar

    with progress_bar(settings.progress) as bar:
        oracle = _calibrate(datasets, calib, specs, settings, out, bar, preparer)

        def runs_for(d: PairDataset, pid: str) -> list[MethodRun]:
            return [
                MethodRun(s, oracle[d.name][s.base]["voxel_size"] if s.oracle else None)
                for s in specs
                if (d.name, pid, s.key) not in done
            ]

        def jobs_of(d: PairDataset) -> Iterator[PairJob]:
            for i in tests[d.name]:
                runs = runs_for(d, d.pair_id(i))
                if runs:
                    yield _job(d, i, runs, settings, "test")

        wanted = {(d.name, d.pair_id(i), s.key) for d in datasets for i in tests[d.name] for s in specs}
        task = bar.add_task("registrations", total=len(wanted), completed=len(wanted & done))

        def on_done(records: list[dict]) -> None:
            store.append(records)
            bar.advance(task, len(records))

        execute(_interleave(datasets, jobs_of, preparer), settings.engine, settings.workers, on_done)

    records = [r for r in store.load() if result_key(r) in wanted]
    finished = datetime.now(timezone.utc).isoformat(timespec="seconds")
    sessions.append(
        {
            "started": meta["started"],
            "finished": finished,
            "wall_time_s": time.time() - started,
            "engine": settings.engine,
            "workers": settings.workers,
        }
    )
    meta.update(started=sessions[0]["started"], finished=finished, wall_time_s=sum(x["wall_time_s"] for x in sessions))
    (out / "run.json").write_text(json.dumps(meta, indent=2))
    return BenchmarkRun(records, oracle, meta, out, unavailable)
