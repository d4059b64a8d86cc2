# The paper's ablation on the demo default: base / albedo_only / displacement_only / full,
# with both of the paper's experiments: the landmark CNN (eyelids from 128 px face crops) and
# the normals U-Net. Use on top of config/config.yaml (the demo scans, wrinkles and renders):
#   .venv/bin/snakemake --workflow-profile workflow/profiles/default --cores 2 all \
#       --configfile config/ablation.yaml
# 6 shards of 16 images, the last 2 held out (64 training and 32 test images per variant),
# and the real-analog set. Run time: docs/performance.md.
render_shards:
  count: 6
  images_per_shard: 16

evaluate:
  test_shards: 2          # 64 training images, 32 test images per variant
  model: {crop_size: 128, channels: [16, 32, 64, 96], convs_per_block: 1, hidden: 256, eyelid_points: 7}
  train: {epochs: 60, batch_size: 16, learning_rate: 0.002, threads: 1}
  normals: {enabled: true, crop_size: 128, channels: [16, 32, 64], epochs: 40, batch_size: 8}
  sets: {renders: true, menpo: true, real_analog: demo}
  baselines: {dlib: true}
