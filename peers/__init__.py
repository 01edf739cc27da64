"""gazegrasp processes: thin shells doing Zenoh and file I/O around the edge core."""
