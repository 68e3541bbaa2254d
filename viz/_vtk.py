"""The VTK/pyvista import hub of the phantom renderer (cf. pyvista's ``plotting/_vtk.py``).

``viz.phantom_render`` imports VTK and pyvista names from here.  The review
scene (``viz.scene``) does not: it imports its few classes from
``vtkmodules`` directly, because ``import vtk`` loads every VTK module and
pyvista's plotting layer imports matplotlib, seconds of the workstation's
launch.  Importing this module does not open a window or choose a backend.
"""

from __future__ import annotations

import pyvista as pv
import vtk
from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray, vtk_to_numpy

__all__ = ["numpy_to_vtk", "numpy_to_vtkIdTypeArray", "pv", "vtk", "vtk_to_numpy"]
