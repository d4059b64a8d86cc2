"""Memory requests that follow a job's real inputs (the ``mem_mb`` of the workflow's rules).

A cluster kills a job that outgrows its request, so a request must follow what the job holds:

* a registration holds the scan's own images (albedo, displacement, edit layer) as float32,
  whatever the size of the textures it bakes: :func:`register_mem_mb` adds their megapixels,
  read from the image headers (:func:`scan_megapixels`) when the job is scheduled;
* a render shard holds Blender's diced geometry and render passes, which grow with the image:
  :func:`render_mem_mb` adds the render resolution's megapixels. Its peak is that of its
  largest image (each image is rendered and written before the next), so the number of
  images per shard does not add up.

The coefficients come from peaks measured on this machine by ``tests/bench/bench_memory.py``
(docs/performance.md), with headroom. Every request is the stage's own need; the workflow adds
Snakemake's processes and multiplies by the attempt.
"""

from __future__ import annotations

import os

#: Snakemake itself inside a cluster job: the sbatch wrapper and the job step each run a
#: Snakemake process (about 430 MB resident each, by sacct's MaxRSS on the test cluster).
SNAKEMAKE_JOB_MB = 1000

#: register_scan: base and per megatexel of the baked maps (all skin tiles).
REGISTER_BASE_MB = 1200
REGISTER_PER_MEGATEXEL_MB = 250
#: register_scan: per megapixel of the scan's own images, summed over albedo, displacement and
#: edit layer (measured: 10.4 MB, the images held as float32 with a copy in decoding; this
#: keeps 1.5x headroom).
REGISTER_PER_SCAN_MEGAPIXEL_MB = 16

#: render_shard / render_showcase: base, per megatexel of one map, per megapixel of the image.
#: The image term is Blender's: adaptive subdivision dices the displaced skin to about a pixel,
#: so the geometry grows with the image's pixels (measured: the largest image of a shard peaked
#: at 1.1 GB at 512 px and 2.5 GB at 1024 px; 2,500 MB a megapixel over the base covers both).
RENDER_BASE_MB = 2000
RENDER_PER_MEGATEXEL_MB = 100
RENDER_PER_MEGAPIXEL_MB = 2500

#: A simulated scan's atlas edge over scan_texel_ratio x the baked texture size: the simulator's
#: atlases measure 1.5x (the demo head) to 2.1x (ICT-FaceKit); a dry run, before any scan is
#: written, counts this upper estimate.
SIMULATED_SCAN_EDGE = 2.5

#: The scan's image files a registration reads (besides the mesh and the landmarks).
SCAN_IMAGES = ("albedo.", "displacement.", "edit_mask.")


def image_pixels(path) -> int:
    """Width x height of an image file from its header (0 when it cannot be opened)."""
    import OpenImageIO as oiio  # on first use: the workflow loads without it

    inp = oiio.ImageInput.open(os.fspath(path))
    if inp is None:
        oiio.geterror()  # clear the message: the job itself names a bad file
        return 0
    try:
        spec = inp.spec()
        return int(spec.width) * int(spec.height)
    finally:
        inp.close()


def scan_megapixels(scan_dir, fallback_px: int) -> float:
    """Megapixels of one scan's images (albedo, displacement, edit layer) in ``scan_dir``.

    A folder whose images do not exist yet (a simulated library in a dry run) counts three
    images of ``fallback_px`` squared.
    """
    try:
        names = sorted(os.listdir(scan_dir))
    except OSError:
        names = []
    images = [os.path.join(scan_dir, n) for n in names if n.startswith(SCAN_IMAGES)]
    if not images:
        return 3 * fallback_px**2 / 2**20
    return sum(image_pixels(p) for p in images) / 2**20


def simulated_scan_px(texture_size: int, scan_texel_ratio: float) -> int:
    """Estimated edge of a simulated scan's images (bounded to the simulator's 8192 px)."""
    return int(min(8192, SIMULATED_SCAN_EDGE * scan_texel_ratio * texture_size))


def register_mem_mb(texture_megatexels: float, scan_megapixels: float) -> float:
    """MB one registration needs: its base, the baked maps and the scan's own images."""
    return (
        REGISTER_BASE_MB
        + REGISTER_PER_MEGATEXEL_MB * texture_megatexels
        + REGISTER_PER_SCAN_MEGAPIXEL_MB * scan_megapixels
    )


def render_mem_mb(texture_megatexels: float, resolution) -> float:
    """MB one render job needs: its base, the textures and the render buffers.

    ``resolution`` is the image side (square) or ``[width, height]``, as ``render.resolution``.
    """
    w, h = resolution if isinstance(resolution, (list, tuple)) else (resolution, resolution)
    return (
        RENDER_BASE_MB
        + RENDER_PER_MEGATEXEL_MB * texture_megatexels
        + RENDER_PER_MEGAPIXEL_MB * w * h / 2**20
    )
