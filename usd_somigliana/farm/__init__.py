"""Farm runs on Dask distributed: chunked bakes stitched as value clips, and spread binds.

This module owns the cluster side of the package (the ``farm`` extra, ``pip install
"usd_somigliana[farm]"``); the core and the USD layer never import Dask.

- :func:`deform_chunked` cuts a frame range into chunks, bakes each chunk into its own
  crate layer (``OUTPUT_STEM.chunks/`` next to the output) by a task on a cluster and
  stitches them into the output with value clips
  (:func:`usd_somigliana.usd.stitch_files`). Each chunk records a fingerprint of what its
  samples depend on (:attr:`usd_somigliana.usd.DeformReport.fingerprint`): a rerun with
  the same arguments keeps the chunks that are complete and still match, and bakes the
  rest. A worker that dies mid-chunk costs only that chunk: the scheduler reruns it on
  another worker, and the writer of the rerun removes the dead one's temporary file.
- :func:`plan_chunks` gives the same chunks as plain command lines, for farm managers that
  run their own jobs (``usdsomigliana deform ... --chunk N --plan``).
- :func:`bind_distributed` computes the coordinate rows of every bound prim block by block
  on the cluster and writes the one bind layer on the client.

A cluster is either a local one started for the run (``workers`` processes of one thread
each, on this machine) or a running ``dask scheduler`` (``scheduler`` address) with its
``dask worker`` processes, on any deployment Dask supports (dask-jobqueue, Kubernetes,
plain hosts); the workers need this package installed and must see the files at the same
paths.

Modules: :mod:`.cluster` (Dask found or refused, clusters, waiting on tasks), :mod:`.bake`
(chunked bakes and their plan) and :mod:`.bind` (spread binds).
"""

from .bake import (
           EVENT_TOPIC,
           Chunk,
           FarmReport,
           bake_chunk,
           chunk_folder,
           deform_chunked,
           plan_chunks,
)
from .bind import BIND_BLOCK_BYTES, bind_distributed
from .cluster import CONNECT_TIMEOUT, FarmError, cluster

__all__ = ["BIND_BLOCK_BYTES", "CONNECT_TIMEOUT", "EVENT_TOPIC", "Chunk", "FarmError",
           "FarmReport", "bake_chunk", "bind_distributed", "chunk_folder", "cluster",
           "deform_chunked", "plan_chunks"]
