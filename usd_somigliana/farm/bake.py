"""Chunked bakes on a cluster: the chunk plan, one task per chunk, fingerprints that let a
rerun keep finished chunks, and the stitch into one layer."""

from __future__ import annotations

import os
import secrets
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..util.atomic import remove_stale
from ..util.checks import ParameterError
from ..util.progress import make_progress
from ..util.signals import check_terminated
from .cluster import FarmError, as_done, cluster, distributed_module

#: The topic of the events chunk tasks log on the scheduler (one per attempt).
EVENT_TOPIC = "usdsomigliana-chunk"


@dataclass
class Chunk:
    """One frame chunk of a farm bake.

    Attributes
    ----------
    frames : list of float
        The frames it writes.
    spec : str
        The same frames as a frame spec (``1001:1024``, ``1001:1047x2`` or a list).
    path : str
        Its layer: ``OUTPUT_STEM.chunks/OUTPUT_STEM.FIRST-LAST.usdc``.
    fingerprint : str
        What its samples depend on (filled by :func:`deform_chunked`).
    status : {"", "baked", "reused", "retried"}
        What the run did with it: baked once, kept from an earlier run, or baked after an
        attempt was lost with its worker.
    worker : str
        The address of the worker that baked it.
    seconds : float
        Wall time of the bake on the worker.
    peak_mib : float
        Peak resident memory of the worker process after the bake (MiB; 0 where the
        platform does not tell).
    """

    frames: list
    spec: str
    path: str
    fingerprint: str = ""
    status: str = ""
    worker: str = ""
    seconds: float = 0.0
    peak_mib: float = 0.0


@dataclass
class FarmReport:
    """What :func:`deform_chunked` did: the ``chunks`` (in frame order), the ``output`` and
    its clip ``manifest``, the seconds spent ``planning`` (checks and fingerprints on the
    client), starting or reaching the cluster (``startup``), ``baking`` (from the cluster
    being ready to the last chunk) and ``stitching``, the ``workers`` the cluster had, and
    the ``notes`` of the chunks baked (each once, as ``"<path>: <note>"``)."""

    chunks: list = field(default_factory=list)
    output: str = ""
    manifest: str = ""
    planning: float = 0.0
    startup: float = 0.0
    baking: float = 0.0
    notes: list = field(default_factory=list)
    stitching: float = 0.0
    workers: int = 0

    def count(self, status: str) -> int:
        return sum(c.status == status for c in self.chunks)


def chunk_folder(output_path) -> str:
    """The folder of a chunked bake's chunk layers: ``OUTPUT_STEM.chunks`` next to it."""
    output = os.path.abspath(os.fspath(output_path))
    return os.path.splitext(output)[0] + ".chunks"


def _check_chunk(chunk) -> int:
    if isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise ParameterError("chunk", f"must be an integer >= 1 (frames per chunk); got "
                                      f"{chunk!r}")
    return int(chunk)


def plan_chunks(output_path, frames, chunk: int) -> list[Chunk]:
    """Cut frames into chunks of ``chunk`` frames (the last may be shorter).

    Parameters
    ----------
    output_path : str or os.PathLike
        The stitched output; the chunks go into :func:`chunk_folder` of it.
    frames : str or iterable of float
        A frame spec or time codes (see :func:`usd_somigliana.usd.parse_frames`).
    chunk : int >= 1

    Returns
    -------
    list of Chunk
    """
    from ..usd.frames import as_frames, frame_text, frames_spec

    chunk = _check_chunk(chunk)
    frames = as_frames(frames)
    folder = chunk_folder(output_path)
    stem = os.path.basename(os.path.splitext(os.fspath(output_path))[0])
    out = []
    for a in range(0, len(frames), chunk):
        part = frames[a:a + chunk]
        name = f"{stem}.{frame_text(part[0])}-{frame_text(part[-1])}.usdc"
        out.append(Chunk(frames=part, spec=frames_spec(part),
                         path=os.path.join(folder, name)))
    return out


def _whole_spec(frames) -> str:
    """The whole range as the chunks' ``within`` (the caller's spec keeps its stride)."""
    from ..usd.frames import as_frames, frames_spec

    return frames if isinstance(frames, str) else frames_spec(as_frames(frames))


def _recorded_fingerprint(path: str) -> str | None:
    """The fingerprint a complete chunk layer records, or None (no file, not a chunk)."""
    from ..usd.files import recorded_chunk_data

    return recorded_chunk_data(path).get("fingerprint")


def _event(message: dict) -> None:
    """Log an event on the scheduler when running as a task (else nothing)."""
    try:
        from distributed import get_worker

        worker = get_worker()
    except (ImportError, ValueError):
        return
    message = dict(message, worker=worker.address)
    worker.log_event(EVENT_TOPIC, message)


def _worker_address() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return "local"


def bake_chunk(source: str, path: str, spec: str, within: str, options: dict,
               fingerprint: str, save_every: int | None = 50, run: str = "") -> dict:
    """Bake one chunk into its layer (the task a worker runs).

    Calls :func:`usd_somigliana.usd.deform_file` with ``within`` (so the end velocities
    use the neighbouring frames) and checks that the run's fingerprint is the one the
    client planned; returns ``{"worker", "seconds", "peak_mib", "notes"}`` (the notes of
    its :class:`usd_somigliana.usd.DeformReport`). Each attempt logs an event on the
    scheduler (topic :data:`EVENT_TOPIC`, with the ``run`` id), by which the client counts
    the attempts lost with a worker.

    Raises
    ------
    ValueError
        What :func:`usd_somigliana.usd.deform_file` raises, or the input changed since the
        run was planned (the fingerprints differ).
    """
    from ..usd.files import deform_file

    _event({"chunk": path, "event": "start", "run": run})
    start = time.perf_counter()
    report = deform_file(source, path, spec, within=within, save_every=save_every, **options)
    if report.fingerprint != fingerprint:
        raise ValueError(f"the input of chunk {os.path.basename(path)} changed after the run "
                         f"was planned (its fingerprint differs): run again")
    return {"worker": _worker_address(), "seconds": time.perf_counter() - start,
            "peak_mib": _peak_mib(), "notes": report.lines()}


def _peak_mib() -> float:
    """Peak resident memory of this process in MiB (0 where unknown)."""
    try:
        import resource
    except ImportError:
        return 0.0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2 ** 20 if sys.platform == "darwin" else peak / 1024


def deform_chunked(input_path, output_path, frames, chunk: int, *,
                   workers: int | None = None, scheduler: str | None = None, prims=None,
                   poisson_ratio: float | None = None, bulge: float | None = None,
                   blend: float | None = None, save_every: int | None = 50,
                   stretch_primvars: bool | None = None,
                   progress: bool | Callable[[int, int], None] | None = None,
                   log: Callable[[str], None] | None = None) -> FarmReport:
    """Bake frame chunks on a Dask cluster and stitch them into one output layer.

    Parameters
    ----------
    input_path : str or os.PathLike
        The bound scene; never modified.
    output_path : str or os.PathLike
        The stitching layer (.usda, .usdc or .usd): it sublayers the input and reads the
        chunk layers as value clips, so that it reads, at every frame, what one
        :func:`usd_somigliana.usd.deform_file` of the whole range writes. The chunks go
        into ``OUTPUT_STEM.chunks/`` next to it, with the clip manifest.
    frames : str or iterable of float
        The whole range (a frame spec such as ``1001:1240`` or time codes).
    chunk : int >= 1
        Frames per chunk.
    workers : int >= 1, optional
        Start a local cluster of this many worker processes (default: the machine's
        cores), one task thread each.
    scheduler : str, optional
        Connect to the running scheduler at this address instead (``tcp://host:8786``).
    prims, poisson_ratio, bulge, blend, save_every, stretch_primvars
        As in :func:`usd_somigliana.usd.deform_file`.
    progress : bool or callable(done, total), optional
        Chunks done out of the chunks to bake (as in :func:`usd_somigliana.usd.deform_file`).
    log : callable(str), optional
        Receives one line per chunk (baked, reused or retried) and one for the stitch.

    Returns
    -------
    FarmReport

    Raises
    ------
    ValueError
        Before any chunk is baked: what :func:`usd_somigliana.usd.plan_deform` refuses for
        a chunk, or invalid paths (as :func:`usd_somigliana.usd.deform_file`).
    usd_somigliana.ParameterError
        An invalid ``chunk``, ``workers`` or ``scheduler``.
    FarmError
        Dask is not installed, the scheduler cannot be reached, or a chunk failed (its
        error, naming the chunk; chunks already complete are kept for a rerun).

    Notes
    -----
    No partial file is left: each chunk and the output are written to a temporary file
    and moved into place when complete (:mod:`usd_somigliana.util.atomic`); the temporary
    files of attempts lost with their worker are removed by the rerun and at the end.
    """
    from ..usd.evaluate import plan_deform
    from ..usd.files import check_paths, open_input, stitch_files

    source, target = check_paths(input_path, output_path)
    chunks = plan_chunks(target, frames, chunk)
    within = _whole_spec(frames)
    if workers is not None and scheduler is not None:
        raise ParameterError("workers", "and scheduler exclude each other: start a local "
                                        "cluster or connect to a running one")
    options = {"prims": prims, "poisson_ratio": poisson_ratio, "bulge": bulge,
               "blend": blend, "stretch_primvars": stretch_primvars}
    log = log or (lambda line: None)
    start = time.perf_counter()
    stage = open_input(source, [(target, "output")],
                       [(chunk_folder(target), "the chunk folder")])
    for c in chunks:  # every check before any work; the fingerprints decide what to keep
        check_terminated()
        c.fingerprint = plan_deform(stage, c.spec, within=within, **options).fingerprint
        if _recorded_fingerprint(c.path) == c.fingerprint:
            c.status = "reused"
            log(f"chunk {c.spec}: reused {c.path} (complete and up to date)")
    del stage
    options["prims"] = None if prims is None else [str(p) for p in prims]
    todo = [c for c in chunks if not c.status]
    report = FarmReport(chunks=chunks, output=target, planning=time.perf_counter() - start)
    if todo:
        folder = chunk_folder(target)
        created = not os.path.isdir(folder)
        try:
            _bake(report, todo, source, within, options, save_every, workers, scheduler,
                  progress, log, folder)
        finally:
            if os.path.isdir(folder):
                for c in chunks:
                    remove_stale(c.path)
                if created and not os.listdir(folder):
                    os.rmdir(folder)  # nothing was baked: leave nothing behind
    check_terminated()
    start = time.perf_counter()
    manifest = os.path.join(chunk_folder(target), "manifest.usda")
    stitched = stitch_files([c.path for c in chunks], target, manifest_path=manifest)
    report.stitching = time.perf_counter() - start
    report.manifest = stitched.manifest
    log(f"stitched {len(chunks)} chunks into {target} in {report.stitching:.2f} s")
    return report


def _bake(report: FarmReport, todo: list, source: str, within: str, options: dict,
          save_every, workers, scheduler, progress, log, folder: str) -> None:
    """Run the chunk tasks on the cluster; fill each chunk's status, worker and seconds, and
    the report's workers, startup and baking."""
    distributed = distributed_module()
    start = time.perf_counter()
    with cluster(workers, scheduler) as client:
        os.makedirs(folder, exist_ok=True)
        report.workers = len(client.scheduler_info(n_workers=-1).get("workers", {}))
        report.startup = time.perf_counter() - start
        start = time.perf_counter()
        futures = {}
        run = secrets.token_hex(8)
        for c in todo:
            key = f"usdsomigliana-chunk-{os.path.basename(c.path)}-{run}"
            future = client.submit(bake_chunk, source, c.path, c.spec, within, options,
                                   c.fingerprint, save_every, run, key=key, pure=False)
            futures[future] = c
        reporter = make_progress(progress, len(todo), "chunks")
        done = 0
        finishing = as_done(distributed, futures)
        try:
            for future in finishing:
                c = futures[future]
                try:
                    result = future.result()
                except distributed.KilledWorker as exc:
                    raise FarmError(f"chunk {c.spec} ({c.path}): every worker that ran "
                                    f"it died ({exc})") from None
                except Exception as exc:
                    raise FarmError(f"chunk {c.spec} ({os.path.basename(c.path)}): "
                                    f"{exc}") from exc
                c.worker, c.seconds = result["worker"], result["seconds"]
                c.peak_mib = result["peak_mib"]
                report.notes += [n for n in result["notes"] if n not in report.notes]
                c.status = "baked"
                done += 1
                reporter(done)
                log(f"chunk {c.spec}: baked on {c.worker} in {c.seconds:.2f} s, worker "
                    f"peak {c.peak_mib:.0f} MiB ({done}/{len(todo)})")
        finally:
            finishing.close()   # cancels what is left after an error or a signal
            reporter.close()
        attempts: dict = {}
        for _, message in client.get_events(EVENT_TOPIC):
            if message.get("event") == "start" and message.get("run") == run:
                attempts[message["chunk"]] = attempts.get(message["chunk"], 0) + 1
        for c in todo:
            if attempts.get(c.path, 1) > 1:
                c.status = "retried"
                log(f"chunk {c.spec}: retried ({attempts[c.path] - 1} attempt"
                    f"{'s' if attempts[c.path] > 2 else ''} lost with a worker)")
        report.baking = time.perf_counter() - start
