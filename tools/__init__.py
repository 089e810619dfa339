"""The ``waterline`` command line: replay, demo, sim, eval, decode, frames, live runs."""
