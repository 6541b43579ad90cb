"""VTK helpers: numpy CT to a bone surface in LPS mm, numpy images to VTK and back."""

from __future__ import annotations

import numpy as np
from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
from vtkmodules.vtkCommonCore import vtkPoints
from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPolyData
from vtkmodules.vtkCommonMath import vtkMatrix4x4
from vtkmodules.vtkCommonTransforms import vtkTransform
from vtkmodules.vtkFiltersCore import vtkFlyingEdges3D, vtkPolyDataNormals, vtkQuadricDecimation
from vtkmodules.vtkFiltersGeneral import vtkTransformFilter


def matrix_to_vtk(m: np.ndarray) -> vtkMatrix4x4:
    vm = vtkMatrix4x4()
    for r in range(4):
        for c in range(4):
            vm.SetElement(r, c, float(m[r, c]))
    return vm


def volume_to_image(hu: np.ndarray) -> vtkImageData:
    """HU array [i, j, k] as vtkImageData in index space (origin 0, spacing 1)."""
    img = vtkImageData()
    img.SetDimensions(*hu.shape)
    # VTK's point order is i fastest: that is numpy's Fortran order of [i, j, k]
    flat = np.asarray(hu, dtype=np.float32).ravel(order="F")
    arr = numpy_to_vtk(flat, deep=True)
    arr.SetName("HU")
    img.GetPointData().SetScalars(arr)
    return img


def bone_surface(hu: np.ndarray, affine: np.ndarray, threshold_hu: float = 200.0,
                 max_voxel_mm: float = 2.0, target_triangles: int = 150_000, progress=None) -> vtkPolyData:
    """Iso-surface of the patient's bone at ``threshold_hu`` in LPS mm.

    The engine prepares the volume (``engine.ct.body_mask.surface_volume``): block-averaged
    to at most ``max_voxel_mm``, the table, cushions and cables outside the body set to air.
    The mesh is decimated to about ``target_triangles``: the 3D view needs shape, not voxels.
    """
    from engine.ct.body_mask import surface_volume

    v, a = surface_volume(hu, affine, max_voxel_mm)
    if progress:
        progress(0.3)
    fe = vtkFlyingEdges3D()
    fe.SetInputData(volume_to_image(v))
    fe.SetValue(0, float(threshold_hu))
    fe.ComputeNormalsOff()
    fe.Update()
    mesh = fe.GetOutput()
    if progress:
        progress(0.6)
    n_tri = mesh.GetNumberOfPolys()
    if n_tri > target_triangles:
        dec = vtkQuadricDecimation()
        dec.SetInputData(mesh)
        dec.SetTargetReduction(1.0 - target_triangles / n_tri)
        dec.Update()
        mesh = dec.GetOutput()
    if progress:
        progress(0.85)
    tf = vtkTransform()
    tf.SetMatrix(matrix_to_vtk(a))
    tp = vtkTransformFilter()
    tp.SetTransform(tf)
    tp.SetInputData(mesh)
    normals = vtkPolyDataNormals()
    normals.SetInputConnection(tp.GetOutputPort())
    normals.SplittingOff()
    normals.Update()
    out = vtkPolyData()
    out.DeepCopy(normals.GetOutput())
    if progress:
        progress(1.0)
    return out


def polydata_points(poly: vtkPolyData) -> np.ndarray:
    pts: vtkPoints = poly.GetPoints()
    return vtk_to_numpy(pts.GetData()).astype(np.float64) if pts is not None else np.zeros((0, 3))
