"""primo: volumetric PriMO deformation with multi-domain RBF surface embedding."""

__version__ = "0.1.0"
