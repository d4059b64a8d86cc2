$schema: "http://json-schema.org/draft-07/schema#"
title: "scan.json: the optional metadata of one scan folder"
description: >-
  Beside scan.obj (or scan.ply) in a scan folder. Every key is optional; a folder without
  scan.json takes the defaults. Lengths convert to the face model's unit (cm for the demo and
  ICT-FaceKit models).
type: object
additionalProperties: false
properties:
  units:
    enum: [null, mm, cm, m, in, model]
    default: null
    description: >-
      Length unit of the mesh vertices and the landmarks. The registration finds the scale
      itself; a declared unit is checked against it (the registered face must measure within
      half to twice the model's face in that unit). null: not declared, not checked; model:
      the face model's unit.
  up:
    enum: ["+x", "-x", "+y", "-y", "+z", "-z"]
    default: "+y"
    description: "The scan's up axis (the top of the head)."
  forward:
    enum: ["+x", "-x", "+y", "-y", "+z", "-z"]
    default: "+z"
    description: "The axis the face looks along; with up, the scan is turned into the model's frame (+y up, +z forward) before registration."
  landmarks:
    type: object
    additionalProperties: false
    default: {}
    properties:
      convention:
        enum: [ibug68]
        default: ibug68
        description: "Label order of landmarks.json: the 68 points of iBUG 300-W, 0-based."
  albedo:
    type: object
    additionalProperties: false
    default: {}
    properties:
      colour_space:
        enum: [auto, srgb, linear]
        default: auto
        description: "auto: 8- and 16-bit images are sRGB-encoded and decoded to linear, float images (EXR, float TIFF) are linear."
  displacement:
    type: object
    additionalProperties: false
    default: {}
    properties:
      units:
        enum: [model, mesh, mm, cm, m, in]
        default: model
        description: "Unit of the displacement values (after midlevel and scale): model (the face model's unit), mesh (the mesh's own unit, converted by the registration's scale), or a length unit."
      scale:
        type: number
        exclusiveMinimum: 0
        default: 1.0
        description: "Factor on the values after subtracting midlevel."
      midlevel:
        type: number
        default: 0.0
        description: "The value that means no displacement (0.5 for many 8-bit maps)."
      colour_space:
        enum: [linear, srgb]
        default: linear
        description: "Displacement maps are data (linear); srgb decodes an sRGB-encoded image first."
