"""incore: a nonsmooth contact dynamics (Moreau–Jean, NLGS) solver for rigid 2D polygons."""
__version__ = "0.1.0"
