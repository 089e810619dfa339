"""The shared language of both halves: errors, pose geometry and the acoustic-modem message format."""
