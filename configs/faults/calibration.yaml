# The camera mount is off by 1.5 mm and 0.4 deg from the nominal X_HC the controller uses.
base: ../gear_assembly.yaml
faults:
  calibration: {translation_mm: [1.5, 0, 0], rotation_deg: [0.4, 0.0, 0.0]}
