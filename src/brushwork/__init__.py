"""brushwork: a level compiler and viewer for Quake-family games."""

__version__ = "0.1.0"
