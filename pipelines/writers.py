"""The result files of ``bufferx slam`` and ``bufferx map`` beyond the pose formats of :mod:`.sequence`: which scan
each pose row is, the loop closures with their decisions, the pose graph for Open3D and g2o, and the settings the
run resolved. Each writes into a
:class:`.results.Results`, so that it lands in ``OUT`` with the run's other results or not at all."""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from .results import Results
from .sequence import Track, write_g2o, write_poses, write_tum


def write_pose_files(results: Results, stem: str, track: Track, poses: list[np.ndarray]) -> None:
    """``<stem>_kitti.txt`` and ``<stem>_tum.txt`` (the scans' times, or their indices without timestamps)."""
    write_poses(results.path(f"{stem}_kitti.txt"), poses)
    write_tum(results.path(f"{stem}_tum.txt"), track.times(), poses)


def write_frames(results: Results, name: str, track: Track) -> None:
    """Which scan each pose row is: row, scan index, timestamp and the scan's name."""
    rows = ["# row\tscan index\ttimestamp [s]\tscan"]
    for row, (k, t, scan) in enumerate(zip(track.indices, track.timestamps, track.names)):
        rows.append(f"{row}\t{k}\t{'' if t is None else f'{t:.9f}'}\t{scan}")
    results.path(name).write_text("\n".join(rows) + "\n")


def write_graph(results: Results, graph: Any, stem: str = "pose_graph") -> None:
    """The pose graph as Open3D's JSON (``<stem>.json``) and g2o's text (``<stem>.g2o``), node 0 fixed."""
    graph.write(results.path(f"{stem}.json"))
    edges = [(e.i, e.j, e.T_i_j, e.information) for e in graph.edges]
    write_g2o(results.path(f"{stem}.g2o"), graph.poses, edges, fixed=[0])


def write_closures(results: Results, closures: list, track: Track) -> None:
    """``closures.txt`` of ``bufferx slam``: every verified closure between two scans of ``track``."""
    rows = ["# i\tj\tscan i\tscan j\taccepted\tfitness\tinlier_rmse\tcorrespondences\treason"]
    for c in closures:
        rows.append(
            f"{c.i}\t{c.j}\t{track.names[c.i]}\t{track.names[c.j]}\t{int(c.accepted)}\t{c.fitness:.4f}\t"
            f"{c.inlier_rmse:.4f}\t{c.num_correspondences}\t{c.reason}"
        )
    results.path("closures.txt").write_text("\n".join(rows) + "\n")


def write_map_closures(results: Results, result: Any, tracks: list[Track]) -> None:
    """``closures.txt`` of ``bufferx map``: the closures between each session and the map (a
    :class:`.multi_session.SessionMap`), then the revisits within each session."""
    rows = ["# session\tmap keyframe (session:scan)\tscan\taccepted\tin consensus\tfitness\tcorrespondences\treason"]
    for s, closures in enumerate(result.closures):
        chosen = {id(c) for c in result.consensus[s]}
        for c in closures:
            m, k = result.keyframes[c.i]
            rows.append(
                f"{s}\t{m}:{tracks[m].names[k]}\t{tracks[s].names[c.j]}\t{int(c.accepted)}\t{int(id(c) in chosen)}\t"
                f"{c.fitness:.4f}\t{c.num_correspondences}\t{c.reason}"
            )
    for s, found in enumerate(result.revisits):
        for c in found:
            rows.append(
                f"{s}\t{s}:{tracks[s].names[c.i]}\t{tracks[s].names[c.j]}\t{int(c.accepted)}\t{int(c.accepted)}\t"
                f"{c.fitness:.4f}\t{c.num_correspondences}\trevisit: {c.reason}"
            )
    results.path("closures.txt").write_text("\n".join(rows) + "\n")


def write_settings(results: Results, settings: dict) -> None:
    """``settings.json``: what the run resolved (its options, the settings models, the KISS-ICP config derived
    from the first scan, the registration's settings with precision and weights digest) and the package version."""
    from bufferx_o3d import __version__

    text = json.dumps({"version": __version__, **settings}, indent=2, sort_keys=True, default=str)
    results.path("settings.json").write_text(text + "\n")
