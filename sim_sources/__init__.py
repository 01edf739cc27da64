"""Data providers: recording readers/writers, the synthetic generator, replay drivers."""
