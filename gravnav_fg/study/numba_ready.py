"""Imported by the study's fork server only (:data:`.executors.WORKER_PRELOAD`): one call of a
cached numba kernel builds numba's typing and target contexts (0.3 s and 38 MB) once, in the
server, instead of in each worker it forks; every estimator, the simulation and the bounds use
numba, so a worker's memory is the same either way and each then loads only its own kernels.
The kernel is a serial one: a parallel kernel would start numba's thread pool in a process that
forks."""

from ..earth import radii

radii(0.5)
