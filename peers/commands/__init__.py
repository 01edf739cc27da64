"""Offline sub-commands of the gazegrasp console script."""
