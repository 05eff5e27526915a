"""vlaos-kit core: a small-scale, CPU-friendly reproduction of VLA-OS.

Data flows one way, one module per stage:
sim -> demos -> annotate -> dataset -> model -> train -> evaluate -> results -> notebooks.
"""

__version__ = "0.1.0"
