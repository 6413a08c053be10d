"""Verification engines: run candidate closures (global registration + refinement + rejection tests) in this
process or on a Ray cluster, with the same results.

A job is a pair of scan ids; :func:`bufferx_o3d.pipelines.loop_closure.verify_loop_closure` does the work in both
engines, so a closure depends only on its two scans, the registration scale and the configuration, never on
the worker or the order. :class:`RayEngine` puts every scan a job needs into Ray's object store once, ships
each job as two object references plus the (small) scale and configuration, and builds the global
registration once per worker process from a picklable factory (:class:`RegistrationFactory`); a worker that
dies has its jobs re-run elsewhere (Ray's ``max_retries``). Results come back in job order. See
``docs/multi-session-mapping.md`` for the cluster layout and the memory per worker.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping, Optional, Sequence

import numpy as np

from .global_registration import GlobalRegistration, default_global_registration, make_global_registration
from .loop_closure import LoopClosure, LoopClosureConfig, verify_loop_closure
from .scale import RegistrationScale

ENGINES = ("in-process", "ray")
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@dataclass(frozen=True)
class VerificationJob:
    """Register scan ``j`` (source, of the session being aligned) onto map keyframe ``i`` (target)."""

    i: int
    j: int


@dataclass(frozen=True)
class RegistrationFactory:
    """A picklable recipe for the global registration, built once per worker: see
    :func:`bufferx_o3d.pipelines.make_global_registration`."""

    method: str = "bufferx"
    preset: str = "accurate"
    weights: Optional[str] = None
    device: Optional[str] = "cpu"
    repetition_check: bool = True

    def __call__(self) -> GlobalRegistration:
        # verify_loop_closure refines the pose and scores it itself: the fit is not measured twice
        return make_global_registration(
            self.method, self.preset, self.weights, self.device, self.repetition_check, measure_fit=False
        )


class InProcessEngine:
    """Runs the jobs one after the other in this process (the default)."""

    name = "in-process"

    def __init__(self, global_registration: Optional[GlobalRegistration] = None):
        self.global_registration = global_registration or default_global_registration()

    def verify(
        self,
        jobs: Sequence[VerificationJob],
        targets: Mapping[int, np.ndarray],
        sources: Mapping[int, np.ndarray],
        scale: RegistrationScale,
        config: LoopClosureConfig,
    ) -> list[LoopClosure]:
        return [
            verify_loop_closure(job.i, job.j, targets[job.i], sources[job.j], scale, self.global_registration, config)
            for job in jobs
        ]

    def close(self) -> None:
        """Nothing to release."""


_WORKER_REGISTRATIONS: dict = {}


def _verify_on_worker(
    factory: Callable[[], GlobalRegistration],
    job: VerificationJob,
    target: np.ndarray,
    source: np.ndarray,
    scale: RegistrationScale,
    config: LoopClosureConfig,
) -> LoopClosure:
    """One job on a Ray worker; the registration is built on the worker's first job and kept."""
    import torch

    torch.set_num_threads(1)
    try:
        register = _WORKER_REGISTRATIONS[factory]
    except (KeyError, TypeError):
        register = factory()
        try:
            _WORKER_REGISTRATIONS[factory] = register
        except TypeError:  # an unhashable factory: built per job
            pass
    return verify_loop_closure(job.i, job.j, target, source, scale, register, config)


class RayEngine:
    """Distributes the jobs over Ray workers (one CPU each); joins a running Ray (``ray.init`` by the caller,
    or ``address``) or starts a local one with ``num_workers`` CPUs on the first call, kept until :meth:`close`."""

    name = "ray"

    def __init__(
        self,
        factory: Callable[[], GlobalRegistration],
        num_workers: int = 1,
        max_retries: int = 3,
        address: Optional[str] = None,
        object_store_mb: int = 256,
    ):
        if num_workers < 1:
            raise ValueError(f"num_workers must be at least 1, got {num_workers}")
        self.factory = factory
        self.num_workers = num_workers
        self.max_retries = max_retries
        self.address = address
        self.object_store_mb = object_store_mb
        self._started = False

    def verify(
        self,
        jobs: Sequence[VerificationJob],
        targets: Mapping[int, np.ndarray],
        sources: Mapping[int, np.ndarray],
        scale: RegistrationScale,
        config: LoopClosureConfig,
    ) -> list[LoopClosure]:
        ray = self._ray()
        remote = ray.remote(num_cpus=1, max_retries=self.max_retries)(_verify_on_worker)
        factory, scale_ref, config_ref = ray.put(self.factory), ray.put(scale), ray.put(config)
        target_refs = {i: ray.put(np.asarray(targets[i])) for i in sorted({job.i for job in jobs})}
        source_refs = {j: ray.put(np.asarray(sources[j])) for j in sorted({job.j for job in jobs})}
        refs = [
            remote.remote(factory, job, target_refs[job.i], source_refs[job.j], scale_ref, config_ref) for job in jobs
        ]
        return list(ray.get(refs))

    def _ray(self):
        """Ray, initialized: the caller's, the cluster at ``address``, or a local one started here (kept for the
        next call; :meth:`close` stops it)."""
        from bufferx_o3d.optional import require

        ray = require("ray", "the 'ray' verification engine")
        if not ray.is_initialized():
            threads = {k: "1" for k in THREAD_VARS}
            kwargs = dict(include_dashboard=False, log_to_driver=False, runtime_env={"env_vars": threads})
            if self.address:
                ray.init(address=self.address, **kwargs)
            else:
                ray.init(num_cpus=self.num_workers, object_store_memory=self.object_store_mb * 2**20, **kwargs)
            self._started = True
        return ray

    def close(self) -> None:
        """Stop the Ray this engine started (a Ray started by the caller is left running)."""
        if self._started:
            import ray

            ray.shutdown()
            self._started = False


def make_engine(
    name: str,
    global_registration: Optional[GlobalRegistration] = None,
    factory: Optional[Callable[[], GlobalRegistration]] = None,
    num_workers: int = 1,
    address: Optional[str] = None,
):
    """``'in-process'`` (runs ``global_registration``) or ``'ray'`` (builds ``factory()`` on each worker)."""
    if name == "in-process":
        return InProcessEngine(global_registration)
    if name == "ray":
        if factory is None:
            raise ValueError("engine 'ray' needs a picklable factory of the global registration (RegistrationFactory)")
        return RayEngine(factory, num_workers=num_workers, address=address)
    raise ValueError(f"unknown engine {name!r}; choose from {', '.join(ENGINES)}")
