"""Benchmarks (speed, memory, accuracy) driven by ``diacube bench``; targets live here."""
