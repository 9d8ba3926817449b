# The operator's teach-in before `taskctl sample`: find the peg with the cell's own means, as
# a person teaching a real cell would, never from the simulator's truth. Grasp the gear, look
# from the viewing pose, detect the platform, approach until f_z, then search (slow spiral)
# until the bore drops over the peg; Align's probes centre the bore on it. The tool's
# measured x/y there is the taught peg position; the contact height is the taught peg top.
tree:
  sequence: TeachPeg
  children:
    - timeout: {seconds: 20}
      name: GraspTimeout
      child:
        Grasp: {gear_mm: [400, -300, 60], yaw_deg: 0, force: 20}
    - Return: {view_mm: [550, 100, 360]}
    - retry: {attempts: 3}
      name: DetectPlatform
      child:
        Detect: {peg_offset_mm: [-25, 0], peg_height_mm: 16, min_confidence: 0.5}
    - timeout: {seconds: 8}
      name: ApproachTimeout
      child:
        ApproachUntilForce: {f_z: 4.0, f_max: 25.0, speed_mm: 4}
    - timeout: {seconds: 60}
      name: SearchTimeout
      child:
        Align: {method: spiral, press_force: 3.0, spiral_speed_mm: 6}
        name: SpiralSearch
