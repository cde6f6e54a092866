"""What the simulator, the model stage and the daemon all stand on: the error root, the channel and
class names, the vehicle profile, compiled kernels and connection strings (nothing here imports them)."""
