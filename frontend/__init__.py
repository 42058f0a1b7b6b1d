"""Image frontend: relative rotations between a reference and a test image, with confidence."""
