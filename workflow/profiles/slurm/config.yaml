# Workflow profile for a SLURM cluster through snakemake-executor-plugin-slurm (1.4.0, pinned in
# pyproject.toml): every job is an `sbatch` job sized from the resources its rule declares
# (mem_mb, runtime in minutes, threads -> --cpus-per-task). Run from the repository root on a
# login node, on storage that the compute nodes share:
#   .venv/bin/snakemake --workflow-profile workflow/profiles/slurm all
# Site settings go on the command line or in your own copy of this file (docs/cluster.md):
# the partition (the cluster's default partition, marked `*` by `sinfo`, when none is given),
# the account, QOS and extra sbatch flags.
executor: slurm
jobs: 100                       # at most this many SLURM jobs queued or running at once
max-jobs-per-timespan: 20/1s    # submission rate
max-status-checks-per-second: 1
latency-wait: 60                # seconds to wait for outputs to appear on shared storage
rerun-incomplete: true          # a job killed mid-write is rerun, never trusted
retries: 1                      # any job once more (node failure, preemption, storage hiccup);
                                # render shards retry twice (rule `retries:`), with more memory
                                # and time on each attempt
keep-going: true                # one identity's failure does not stop the others
printshellcmds: true
show-failed-logs: true
default-resources:
  mem_mb: 2000
  runtime: 30
  # slurm_partition: <partition>  # else the cluster's default partition
  # slurm_account: <account>      # else no -A (the plugin guesses from sacct)
# Small jobs travel together (`group:` in workflow/rules/*.smk; local runs ignore groups): the
# jobs of one group that depend on each other form one sbatch job (an identity's registrations,
# an identity's masks, cleanup, tension maps and aggregation, all atlas jobs with their summary),
# and group-components bundles that many such independent sets into one sbatch job.
# The graft selections and grafts join groups here, not in their rules: every one of them
# depends on the graft candidate listing, so Snakemake's check of a group's ancestors grows
# with targets x candidates, and a dry run without this profile stays linear in the identities.
groups:
  select_graft_source: graft_select
  graft_wrinkles: graft
group-components:
  atlas: 64
  register: 1
  wrinkles: 2
  graft_select: 16
  graft: 16
# The size of one group job: Snakemake packs a group's jobs into layers no wider than these
# (cores and mem_mb; runtime adds up over the layers). On a cluster the scheduler does not cap
# cores, and mem_mb is counted per job, so neither limits how many jobs run at once (`jobs`).
cores: 8        # also caps the threads of one job (--set-threads above 8 needs --cores)
resources:
  mem_mb: 32000
