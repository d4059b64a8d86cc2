# The fidelity renders at the production dataset's framing (config/paper.yaml's resolution and
# framing) beside the run's own; layered on the demo:
#   snakemake --cores 2 fidelity_table --configfile config/config.yaml config/fidelity-production.yaml
# Each framing renders into results/fidelity/<name>/ and adds its rows to fidelity.csv.
fidelity:
  framings:
    own: {}
    production:
      resolution: 512
      framing: {mode: face}
