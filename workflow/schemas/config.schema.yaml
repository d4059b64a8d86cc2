$schema: "https://json-schema.org/draft/2020-12/schema"
description: >
  Configuration of the mesh-tension wrinkle pipeline. Every key has a default here, so a config
  file only names what it changes. Unknown keys are errors (additionalProperties: false), so a
  typo stops the run at load time instead of being ignored.
type: object
additionalProperties: false
properties:
  seed:
    type: integer
    minimum: 0
    default: 42
    description: >
      Master seed. Every random draw comes from numpy.random.default_rng seeded by
      (seed, stage, identity or shard), so outputs do not depend on --cores.
  model:
    type: object
    description: The face model every stage reads (results/model/face_model.npz).
    additionalProperties: false
    default: {}
    properties:
      source:
        type: string
        enum: [demo, ict]
        default: demo
        description: >
          demo: the procedural model built by code (no external data). ict: ICT-FaceKit read in
          place from model.path (the files are never copied into results/).
      path:
        type: string
        default: ../shared/ict-facekit
        description: >
          ICT-FaceKit folder (the one holding FaceXModel/), relative to the working directory or
          absolute. Used only when source is ict.
      resolution:
        type: integer
        minimum: 1
        maximum: 4
        default: 1
        description: >
          Grid density of the procedural demo model; 1 gives about 5k-10k vertices, each step
          up about four times as many. Used only when source is demo.
      expressions:
        type: array
        items: {type: string}
        default: []
        description: >
          Expression shapes to load from the model (empty: all it has). Unknown names are an
          error that lists the model's names.
  tension:
    type: object
    description: >
      Weighting of raw mesh tension t (paper Sec. 3.1): t' = strength * t + bias, then
      compression max(t', 0) and expansion max(-t', 0), each propagated over the vertex graph.
    additionalProperties: false
    default: {}
    properties:
      strength:
        type: number
        exclusiveMinimum: 0
        default: 1.0
        description: Scale s of the raw tension before the split (larger gives stronger wrinkles).
      bias:
        type: number
        minimum: -1
        maximum: 1
        default: 0.0
        description: >
          Offset b added to the scaled tension: positive favours compression, negative
          expansion. (The Blender add-on subtracts it instead; see stages/tension.py.)
      expansion_iterations:
        type: integer
        minimum: -20
        maximum: 20
        default: 0
        description: >
          Rings of morphological dilation (positive) or erosion (negative) of the expansion
          weights over the vertex graph.
      compression_iterations:
        type: integer
        minimum: -20
        maximum: 20
        default: 0
        description: The same for the compression weights.
  atlas:
    type: object
    description: >
      The tension atlas: per-vertex tension of every model expression against the template,
      a UV-space preview (compression red, expansion green) and per-expression statistics.
    additionalProperties: false
    default: {}
    properties:
      preview_size:
        type: integer
        enum: [128, 256, 512, 1024, 2048, 4096]
        default: 512
        description: Edge length in texels of each UDIM tile in the preview PNG.
      preview_gain:
        type: number
        exclusiveMinimum: 0
        default: 5.0
        description: >
          Display gain of the preview (weights times gain, clipped to 1). Expression tension is
          often a few percent, which would be nearly black at gain 1. Data files are unscaled.
