"""The OpenGL renderer the console's 3D view gets on this machine (VTK, as the console uses it).

    xvfb-run -a .venv/bin/python bench/gl_info.py      # prints {"renderer": ..., "version": ..., "vendor": ...}

Run in its own process (``main.py bench --full`` does, under xvfb-run without a display):
``engine/`` may not import VTK.
"""

from __future__ import annotations

import json
import re
import sys


def main() -> int:
    import vtk

    rw = vtk.vtkRenderWindow()
    rw.SetOffScreenRendering(1)
    rw.SetSize(64, 64)
    rw.AddRenderer(vtk.vtkRenderer())
    rw.Render()
    caps = rw.ReportCapabilities() or ""
    field = lambda name: (re.search(rf"OpenGL {name} string:\s*(.+)", caps) or [None, None])[1]   # noqa: E731
    print(json.dumps({"renderer": field("renderer"), "version": field("version"), "vendor": field("vendor"),
                      "vtk": vtk.vtkVersion.GetVTKVersion()}))
    rw.Finalize()
    return 0


if __name__ == "__main__":
    sys.exit(main())
