"""Pure Taichi kernels of adp_ti (installed as ``adp_ti.kernels``).

Rules: no I/O, no ``ti.init``, no module-level fields, relative imports only.
``layout`` holds the plain-Python constants (reason codes, output columns) shared
with the NumPy reference; it imports no Taichi, so importing it is free.
"""
