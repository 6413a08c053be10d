"""Run the SLAM example or the multi-session benchmark with the pipelines of an earlier commit (the odometry-drift
gate), for the before / after tables of this folder.

    git archive 289dc68 pipelines examples benchmarks | tar -x -C /tmp/old    # the commit before the change
    python docs/results/loop-closure-drift/old_gate.py /tmp/old slam --quick --seed 0
    python docs/results/loop-closure-drift/old_gate.py /tmp/old benchmark --frames 300 --seed 9000 --verification-cache

The old ``pipelines/`` folder is imported as ``bufferx_o3d.pipelines`` (the rest of the package is this tree's).
The benchmark keys its verification cache as this tree's benchmark does (:func:`verification_settings`: only the
settings a verification depends on), so the old and the new acceptance judge the same verified closures.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]


def _load(name: str, path: Path, package_dir: Path | None = None):
    spec = importlib.util.spec_from_file_location(
        name, path, submodule_search_locations=[str(package_dir)] if package_dir else None
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def main() -> None:
    if len(sys.argv) < 3 or sys.argv[2] not in ("slam", "benchmark"):
        raise SystemExit("usage: old_gate.py OLD_TREE slam|benchmark [arguments of the script]")
    old, what, argv = Path(sys.argv[1]), sys.argv[2], sys.argv[3:]
    import bufferx_o3d

    bufferx_o3d.pipelines = _load("bufferx_o3d.pipelines", old / "pipelines" / "__init__.py", old / "pipelines")
    if what == "slam":
        _load("old_slam_example", old / "examples" / "slam_loop_closure.py").main(argv)
        return
    bench = _load("old_multi_session", old / "benchmarks" / "multi_session.py")
    new = _load("new_multi_session", REPO / "benchmarks" / "multi_session.py")
    bench.CachedEngine._key = new.CachedEngine._key
    bench.main(argv)


if __name__ == "__main__":
    main()
