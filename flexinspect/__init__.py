"""flexinspect: recipe-driven batch inspection of SMD parts (Roh et al. 2002)."""

__version__ = "0.1.0"
