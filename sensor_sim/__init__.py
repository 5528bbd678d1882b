"""Sensor simulator: per-room roof-crack (rc) and toxic-gas (tg) readings served over Zenoh."""
