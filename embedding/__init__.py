"""Multi-domain RBF surface embedding: sampling, domains, RBF, seam smoothing, baselines.

This package knows nothing of the PriMO solver; it maps centre displacements to surface vertices."""
