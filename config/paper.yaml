# The paper's scale (Raman et al., WACV 2023, Sec. 4): 208 scanned identities, 52 of them with
# posed-expression scans, 4096 px textures, 100,000 training images (here 1,000 shards of 100).
# Layered on the demo default: `snakemake -n all --configfile config/paper.yaml`; with the ICT
# model: `--configfile config/ict.yaml config/paper.yaml`. The dry run plans every job without
# reading any big file; tests/bench/bench_dryrun.py times it.
scans:
  identities: 208
  expression_identities: 52
  expressions: [surprise, smile, frown, squint, blink, wink_L, wink_R, disgust, pucker, mouth_open]
  texture_size: 4096

atlas:
  preview_size: 1024

render_shards:
  count: 1000
  images_per_shard: 100
  variants: [base, albedo_only, displacement_only, full]

render:
  # face-framed 512 px images, as face-crop training sets are (docs/fidelity.md, "Framing"):
  # 0.33-0.38 mm per pixel at the face centre, where the wrinkles' normal change is resolved
  resolution: 512
  framing: {mode: face}
  samples: 16
