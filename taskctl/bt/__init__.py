"""The task-tree language: YAML task files to py_trees trees (loader), the grammar and
behaviour reference (``taskctl tree --behaviours``), and the tree's display (text, DOT, SVG)."""
