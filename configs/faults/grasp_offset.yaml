# The first grasp holds the gear 1.5 mm off the tool axis (along the fingers' closing axis, hand y).
base: ../gear_assembly.yaml
faults:
  grasp: {offset_mm: [0, 1.5]}
