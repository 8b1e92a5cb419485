"""Read cusp's VTK files with VTK's own readers (the library ParaView is built on) and dump what
they hold as JSON, for tests/vtk_readers.rs to compare with the values cusp wrote.

    python read_vtk.py OUT.json FILE...

Legacy `.vtk` goes through vtkDataSetReader (the reader ParaView uses for legacy files), `.vti`
through vtkXMLImageDataReader and `.vtp` through vtkXMLPolyDataReader. Any error or warning
VTK prints while reading fails the run (exit status 1), as does a reader error code.
"""

import json
import sys

from vtkmodules.util.numpy_support import vtk_to_numpy
from vtkmodules.vtkCommonCore import vtkOutputWindow, vtkStringOutputWindow
from vtkmodules.vtkIOLegacy import vtkDataSetReader
from vtkmodules.vtkIOXML import vtkXMLImageDataReader, vtkXMLPolyDataReader


def arrays(data):
    out = {}
    for i in range(data.GetNumberOfArrays()):
        a = data.GetArray(i)
        out[a.GetName()] = {
            "components": a.GetNumberOfComponents(),
            "tuples": a.GetNumberOfTuples(),
            "values": [float(v) for v in vtk_to_numpy(a).reshape(-1)],
        }
    return out


def cells(cell_array):
    return {
        "count": cell_array.GetNumberOfCells(),
        "connectivity": [int(v) for v in vtk_to_numpy(cell_array.GetConnectivityArray())],
        "offsets": [int(v) for v in vtk_to_numpy(cell_array.GetOffsetsArray())],
    }


def read(path):
    if path.endswith(".vtk"):
        r = vtkDataSetReader()
        r.ReadAllScalarsOn()
        r.ReadAllVectorsOn()
    elif path.endswith(".vti"):
        r = vtkXMLImageDataReader()
    elif path.endswith(".vtp"):
        r = vtkXMLPolyDataReader()
    else:
        raise SystemExit(f"{path}: not a .vtk, .vti or .vtp file")
    r.SetFileName(path)
    r.Update()
    d = r.GetOutput()
    info = {
        "class": d.GetClassName(),
        "error_code": r.GetErrorCode(),
        "points": d.GetNumberOfPoints(),
        "cells": d.GetNumberOfCells(),
        "point_data": arrays(d.GetPointData()),
        "cell_data": arrays(d.GetCellData()),
    }
    if d.IsA("vtkImageData"):
        info["dimensions"] = list(d.GetDimensions())
        info["origin"] = list(d.GetOrigin())
        info["spacing"] = list(d.GetSpacing())
    if d.IsA("vtkPolyData"):
        info["coordinates"] = [float(v) for v in vtk_to_numpy(d.GetPoints().GetData()).reshape(-1)]
        info["verts"] = cells(d.GetVerts())
        info["lines"] = cells(d.GetLines())
        info["polys"] = cells(d.GetPolys())
    if hasattr(r, "GetHeader") and r.GetHeader():
        info["header"] = r.GetHeader()
    return info


def main():
    log = vtkStringOutputWindow()
    vtkOutputWindow.SetInstance(log)
    out, files = sys.argv[1], sys.argv[2:]
    result = {f: read(f) for f in files}
    messages = log.GetOutput().strip()
    with open(out, "w") as fh:
        json.dump({"files": result, "vtk_messages": messages}, fh)
    bad = [f for f, i in result.items() if i["error_code"] != 0]
    if messages or bad:
        print(f"VTK reported problems: {messages or ''} {bad}")
        sys.exit(1)
    print(f"read {len(files)} files with VTK's readers")


if __name__ == "__main__":
    main()
