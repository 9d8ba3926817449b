# The camera drops the first frame Detect asks for: Detect fails and takes another picture.
base: ../gear_assembly.yaml
faults:
  camera_drop: {at: Detect, frames: 1}
