"""Speed and size benchmarks, callable as ``waterline bench``."""
