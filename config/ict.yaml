# The same pipeline on the ICT-FaceKit model (MIT). Point model.path at your ICT-FaceKit
# folder (the one holding FaceXModel/); it is read in place, never copied.
#   snakemake --cores 2 --configfile config/ict.yaml all
seed: 42

model:
  source: ict
  path: ../shared/ict-facekit

tension:
  # expression tension is a few percent: strength 8 maps typical compression (~0.12) to ~1
  strength: 8.0
  bias: 0.0
  expansion_iterations: 0
  compression_iterations: 0

atlas:
  preview_size: 512
  preview_gain: 1.0

scans:
  source: demo
  identities: 4
  expression_identities: 2
  expressions: [surprise, smile, squint, blink]
  texture_size: 512

wrinkles:
  temperature: 0.05

graft:
  k: 1

render_shards:
  count: 2                # or: snakemake --set-scatter render=N
  images_per_shard: 4
  variants: [base, albedo_only, displacement_only, full]

render:
  resolution: 192
  samples: 12

evaluate:
  test_shards: 1
  model: {crop_size: 64, channels: [16, 32, 64, 96], hidden: 256, eyelid_points: 7}
  train: {epochs: 10, batch_size: 16, threads: 1}
  sets: {renders: true, menpo: true}
  baselines: {dlib: true}
