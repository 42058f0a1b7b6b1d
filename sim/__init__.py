"""Scenario simulator: truth attitude, primary/secondary gyros, rendered camera frames."""
