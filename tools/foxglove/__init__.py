"""The Foxglove layout shipped with waterline (``waterline_layout.json``) and the code that builds it."""
