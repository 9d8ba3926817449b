# The whole assembly, as the paper runs it: grasp from the tray, back to the viewing pose,
# stage 1 (detect, approach until f_z) and stage 2 (align, lower to h_t, rotate to mesh).
# Parameters are SI; `_mm` / `_deg` / `_ms` suffixes are converted on load.
#
# Recovery, where a person would recover (a fault-free run takes none of these branches):
# - GraspGear: a gear still in hand from a failed attempt goes back to the tray (PutBack), and
#   a grasp whose finger check fails is tried again (the gripper opens, returns above the tray).
# - DetectPlatform: another picture when the camera dropped the frame or the detection was weak.
# - ApproachOrRedetect: retract above the estimate and approach again (NaN or spiking force,
#   no contact); then re-detect from the viewing pose and approach once more.
# - AlignOrSearch: the policy first; when it fails, re-approach where the policy stopped and fall
#   back to a slow spiral search about that point.
# - Regrasp: when a later stage fails, the whole task once more (PutBack + a fresh grasp);
#   when that fails too the run gives up and the runner holds the arm at rest.
tree:
  retry: {attempts: 2}
  name: Regrasp
  child:
    sequence: GearAssembly
    children:
      - timeout: {seconds: 20}
        name: GraspGear
        child:
          sequence: GraspStage
          children:
            - selector: PutBack
              children:
                - inverter: {}
                  name: HandEmpty
                  child:
                    CheckBlackboard: {key: /grasp/gear_in_hand, expected: true}
                - sequence: ReturnToTray
                  children:
                    - Retreat: {height_mm: 30}
                      name: LiftOff
                    - Return: {view_mm: [400, -300, 100]}
                      name: AboveTray
                    - Return: {view_mm: [400, -300, 60.5]}
                      name: OnTray
                    - Release: {}
                      name: LetGo
                    - Retreat: {height_mm: 40}
                      name: Clear
            - retry: {attempts: 2}
              name: RetryGrasp
              child:
                Grasp: {gear_mm: [400, -300, 60], yaw_deg: 0, force: 20}
      - Return:
          view_mm: [550, 100, 360]
          xy_range_mm: [50, 50]       # the paper's "any position of the x/y plane": seeded per run
      - retry: {attempts: 3}
        name: DetectPlatform
        child:
          Detect: {peg_offset_mm: [-25, 0], peg_height_mm: 16, min_confidence: 0.5}
      - selector: ApproachOrRedetect
        children:
          - retry: {attempts: 2}
            name: RetryApproach
            child:
              selector: ApproachOnce
              children:
                - timeout: {seconds: 8}
                  name: ApproachTimeout
                  child:
                    ApproachUntilForce: {f_z: 4.0, f_max: 25.0, speed_mm: 4}
                - sequence: Retract        # failed: straight up, let a transient pass, then retry
                  children:
                    - Retreat: {height_mm: 10}
                      name: RetractUp
                    - Wait: {seconds: 0.2}
                    - Fail
          - sequence: Redetect
            children:
              - Return: {view_mm: [550, 100, 360]}
                name: ReturnToView
              - retry: {attempts: 2}
                name: DetectAgain
                child:
                  Detect: {peg_offset_mm: [-25, 0], peg_height_mm: 16, min_confidence: 0.5}
              - timeout: {seconds: 8}
                name: ApproachAgain
                child:
                  ApproachUntilForce: {f_z: 4.0, f_max: 25.0, speed_mm: 4}
      - selector: AlignOrSearch
        children:
          - timeout: {seconds: 25}      # the feeling policy: ~0.42 s a touch, 60 touches at most
            name: AlignPolicy
            child:
              # local_patience 6: the local search (Align's safety net) starts at the policy's 6th
              # stall (arrived, or back at a point it touched), not its first: a feeling policy's
              # touches differ enough that it often breaks a cycle by itself.
              # decode [schedule]: the step schedule of the policy's manifest between the network and
              # the servo (each reversal shrinks the later offsets); the run's align record counts
              # the steps it changed and credits a hole found after them to policy+schedule
              Align: {method: ppo, policy: models/policies/ppo_touch, press_force: 3.0, local_patience: 6,
                      decode: [schedule]}
          - sequence: SpiralFallback
            children:
              - timeout: {seconds: 8}
                name: Reapproach
                child:
                  ApproachUntilForce: {f_z: 4.0, f_max: 25.0, speed_mm: 4}
              - timeout: {seconds: 30}   # at 6 mm/s the spiral reaches 3.8 mm in 30 s
                name: AlignSpiral
                child:
                  # half the baseline's speed: at 12 mm/s the bore crosses the hole (0.3 mm of
                  # play) in 25 ms, often too short to drop; the re-approach goes to the policy's
                  # last local search when it is within 3 mm of the camera's estimate (Align's
                  # refine_estimate, refine_radius), else back to the camera's estimate
                  Align: {method: spiral, press_force: 3.0, spiral_speed_mm: 6}
                  name: SpiralSearch
      - LowerTo: {h_t_mm: 3.6}
      - timeout: {seconds: 8}
        name: MeshGear
        child:
          RotateToMesh: {press_force: 2.0, sweep_deg: 10}
      - Release: {}
      - Retreat: {height_mm: 50}
