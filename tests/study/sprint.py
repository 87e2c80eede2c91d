"""A short straight course for fast tests of the synthetic study (tests/study/test_power.py,
tests/study/test_power_cluster.py)."""

SPRINT = """
# A short straight course for a fast test: one gate, the finish 30 m from the start.
id = "sprint"
version = 1
name = "Sprint (test course)"

[defaults]
star_radius = 0.5
gate_thickness = 0.3
star_inset = 0.6

[start]
position = [0, 0, 5]
heading_deg = 0

[finish]
point = [30, 0, 5]
normal = [1, 0]

[[walls]]
name = "floor"
center = [15, 0, -0.5]
size = [44, 18, 1]

[[walls]]
name = "ceiling"
center = [15, 0, 12.5]
size = [44, 18, 1]

[[walls]]
name = "left"
center = [15, 8.5, 6]
size = [44, 1, 12]

[[walls]]
name = "right"
center = [15, -8.5, 6]
size = [44, 1, 12]

[[gates]]
center = [15, 1.5, 5.5]
normal = [1, 0]
opening = [8, 6]
panel_center = [15, 0, 6]
panel_size = [16, 12]
stars = { columns = 6, rows = 4 }
"""
