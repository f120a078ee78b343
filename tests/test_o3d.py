"""open3d without its web viewer: the start-up it saves, and nothing of open3d lost."""
from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

pytest.importorskip("open3d")


def _python(code: str) -> str:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], check=True, capture_output=True,
                          text=True).stdout


def test_open3d_comes_without_plotly_and_dash_and_still_works():
    out = _python("""
        import sys
        import numpy as np
        from arcpro_geo.o3d import open3d
        o3d = open3d()
        print("dash" in sys.modules, "plotly" in sys.modules)
        scene = o3d.t.geometry.RaycastingScene(nthreads=1)
        v = o3d.core.Tensor(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float32))
        scene.add_triangles(v, o3d.core.Tensor(np.array([[0, 1, 2]], dtype=np.uint32)))
        hit = scene.compute_closest_points(o3d.core.Tensor(np.array([[0.2, 0.2, 1.0]], dtype=np.float32)))
        print(hit["primitive_ids"].numpy().tolist())
        print(open3d() is o3d)
    """).split()
    assert out == ["False", "False", "[0]", "True"]


def test_the_viewer_functions_import_the_real_module_when_called():
    out = _python("""
        import sys
        import numpy as np
        from arcpro_geo.o3d import open3d
        o3d = open3d()
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).random((20, 3))))
        fig = o3d.visualization.get_plotly_fig([pcd])
        print(type(fig).__module__.split(".")[0], "plotly" in sys.modules)
        print(o3d.visualization.draw_plotly.__module__)
    """).split()
    assert out == ["plotly", "True", "open3d.visualization.draw_plotly"]


def test_the_package_imports_open3d_only_through_the_stand_in():
    """Every ``import open3d`` of the package goes through arcpro_geo.o3d (a direct one imported
    first would bring plotly and dash back)."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    direct = [str(p.relative_to(root)) for d in ("arcpro_geo", "processing", "tiling", "export")
              for p in (root / d).rglob("*.py")
              if p.name != "o3d.py" and re.search(r"^\s*(import open3d|from open3d)", p.read_text(), re.M)]
    assert direct == []
