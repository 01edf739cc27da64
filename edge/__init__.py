"""gazegrasp core: pure, deterministic objects (arrays in, arrays/events out). No I/O, no Zenoh."""
