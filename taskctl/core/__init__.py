"""The core every layer uses: errors, typed configs, file I/O, timing, blackboard keys, the
tree's clock, the paper's metrics. Imports nothing of the project above it."""
