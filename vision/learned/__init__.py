"""The learned shoot-instance model: training (needs the [train] extra) and
the onnxruntime run path (numpy/OpenCV post-processing, no torch)."""
