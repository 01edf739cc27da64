"""The runtime the peer processes and the commands share (the peers themselves are the modules of :mod:`peers`)."""
