# What each job asks a cluster for (workflow/profiles/slurm; a local run only uses threads and
# checks mem_mb against --resources). From the peak memory and wall time measured at two texture
# sizes (docs/cluster.md), with headroom: a base plus a part per megatexel
# of one map (all skin tiles) where a stage holds whole textures, times the attempt (twice on the
# first retry), so a job that SLURM killed for memory or time asks for more the next time.
import math

from stages import resources  # noqa: E402
from stages.heal import job_tmpdir as job_tmp_path  # noqa: E402

MEGATEXELS = TEXTURE_SIZE**2 * len(TILES) / 2**20
SNAKEMAKE_JOB_MB = resources.SNAKEMAKE_JOB_MB
#: Wall time of one render shard: the demo renders take ~5 s each (192 px, 12 samples, 2 threads,
#: under load); half a minute per image and variant keeps headroom for larger scenes.
RENDER_MINUTES = 10 + config["render_shards"]["images_per_shard"] * len(VARIANTS) / 2


def mem_request(base_mb, per_megatexel_mb=0):
    """Resource function: the stage's ``base_mb + per_megatexel_mb * MEGATEXELS`` MB times the
    attempt, plus Snakemake's own processes in the job."""

    def mem_mb(wildcards, attempt):
        return int(SNAKEMAKE_JOB_MB + (base_mb + per_megatexel_mb * MEGATEXELS) * attempt)

    return mem_mb


def register_mem(wildcards, attempt):
    """Resource function of a registration: its base, the baked maps and the scan's own images
    (their headers, read when the job is scheduled; a simulated scan not yet written counts
    the simulator's scan texture size), times the attempt (stages.resources)."""
    ratio = config["scans"]["scan_texel_ratio"]
    simulated = IDENTITY[wildcards.identity]["simulated"]
    fallback = resources.simulated_scan_px(TEXTURE_SIZE, ratio) if simulated else 0
    mp = resources.scan_megapixels(scan_dir(wildcards), fallback)
    return int(SNAKEMAKE_JOB_MB + resources.register_mem_mb(MEGATEXELS, mp) * attempt)


def render_mem(resolution):
    """Resource function of a render job: its base, the textures and the render buffers of
    ``resolution`` (a side or [width, height]) in pixels, times the attempt (stages.resources)."""

    def mem_mb(wildcards, attempt):
        return int(SNAKEMAKE_JOB_MB + resources.render_mem_mb(MEGATEXELS, resolution) * attempt)

    return mem_mb


def job_tmpdir(rule):
    """Resource function: the job's own temporary folder (its TMPDIR) under .snakemake/tmp/.

    What a killed job leaves there (Blender's blender_* folder, the renderer's frames) is
    removed when the next run starts, instead of piling up in the system's temporary folder.
    """

    def tmpdir(wildcards):
        return job_tmp_path(rule, dict(wildcards.items()))

    return tmpdir


def runtime_request(base_min, per_megatexel_min=0):
    """Resource function: wall-time request in minutes, times the attempt."""

    def runtime(wildcards, attempt):
        return int(math.ceil((base_min + per_megatexel_min * MEGATEXELS) * attempt))

    return runtime
