"""The arm's cell: obstacles read from a cell file (`file`, `model`), the links as capsules and
the compiled clearance between them (`clearance`, `kernels`)."""

from app.cell.clearance import CellClearance, Closest, Sweep, link_capsules
from app.cell.file import load_cell, parse_cell, shipped_cells
from app.cell.model import Box, Cell, CellError, Cylinder, Plane, Sphere

__all__ = ["Box", "Cell", "CellClearance", "CellError", "Closest", "Cylinder", "Plane", "Sphere",
           "Sweep", "link_capsules", "load_cell", "parse_cell", "shipped_cells"]
