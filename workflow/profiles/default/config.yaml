# Workflow profile for a laptop or workstation (used by `make all`; pass it yourself with
# `snakemake --workflow-profile workflow/profiles/default`).
cores: 2
printshellcmds: true
# the terminal shows Snakemake's progress; each job's details and output are in logs/<rule>/
quiet: [rules]
rerun-incomplete: true
show-failed-logs: true
default-resources:
  mem_mb: 2000
  runtime: 30
