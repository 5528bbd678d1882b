"""The kernel's edge: what touches the outside world (the Zenoh bus and the shell that runs a
core on it, the secure profile's files and access watch, the command-line plumbing, atomic
file writes). The rest of the kernel is the pure domain: mine, protocol, keys, hazards,
planning, clock rules."""
