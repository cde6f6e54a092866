"""The channel and class names, in the order used everywhere (CLI, JSON, arrays, MCAP topics)."""

#: The four measured outputs: altitude z (m, up), roll, pitch, yaw (rad).
OUTPUTS = ("z", "roll", "pitch", "yaw")
#: The four control inputs, in the same order as the outputs they mainly drive (SI: N, N m, N m, N m).
INPUTS = ("u_z", "u_phi", "u_theta", "u_psi")
#: The sensors a fault can be isolated to: one per output.
SENSORS = OUTPUTS
#: The classifier's classes: no fault, then one per sensor.
CLASSES: tuple[str, ...] = ("none", *SENSORS)
