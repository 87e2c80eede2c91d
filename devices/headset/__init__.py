"""The Quest 3S headset and controllers through OpenXR (pyopenxr)."""
