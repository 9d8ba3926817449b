"""The gear cell's backend-neutral description, shared by every physics backend.

- :mod:`hw.cell.gears`: involute gear profiles and their convex collision pieces;
- :mod:`hw.cell.scene`: the platform, parts, tray and look parameters, the platform's draw;
- :mod:`hw.cell.world`: the realistic world's imperfections (one draw per cell) and sensor noise;
- :mod:`hw.cell.assets`: the procedural textures and meshes, cached on disk;
- :mod:`hw.cell.truth`: the ground truth (on the peg, seated, meshed) from an engine's gear pose.
"""
