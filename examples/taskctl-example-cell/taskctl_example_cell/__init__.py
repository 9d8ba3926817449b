"""An out-of-tree taskctl backend: ``pip install -e examples/taskctl-example-cell`` registers
``backend: {type: example_cell}`` through the ``taskctl.backends`` entry point."""
