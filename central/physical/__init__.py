"""Central's physical layer: calibration, tracking, cell vision, control, radio (DESIGN §7).

``calibration``, ``tracking`` and ``cellvision`` use OpenCV; ``control``, ``radio`` and
``separation`` are pure (numpy only, time passed in).
"""
