"""A URDF's meshes stay inside its folder and its package folders, whatever form
``package_dirs`` takes: a lone string (which would be iterated character by character), a
path object, the file system's root, non-path entries are refused by name.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from mobman.errors import RobotSpecError, URDFError
from mobman.robots.urdf_check import read_urdf

URDF = """<robot name="r">
  <link name="base"/>
  <link name="a"><visual><geometry><mesh filename="{mesh}"/></geometry></visual>
  <inertial><mass value="1"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/>
  </inertial></link>
  <joint name="j" type="revolute"><parent link="base"/><child link="a"/>
  <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>"""

STL = b"solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n" \
      b"endloop\nendfacet\nendsolid t\n"


@pytest.fixture
def layout(tmp_path):
    """robot/r.urdf whose mesh points outside its folder, to secret/s.stl."""
    (tmp_path / "robot").mkdir()
    (tmp_path / "secret").mkdir()
    (tmp_path / "secret" / "s.stl").write_bytes(STL)
    urdf = tmp_path / "robot" / "r.urdf"
    urdf.write_text(URDF.format(mesh=str(tmp_path / "secret" / "s.stl")))
    return tmp_path, urdf


def _root_of(path: Path) -> str:
    return path.anchor or "/"


@pytest.mark.parametrize("form", ["str", "bytes", "path", "root-list", "root-str",
                                  "int-entry", "empty-entry", "dict"])
def test_package_dirs_of_the_wrong_form_are_refused(layout, form):
    tmp, urdf = layout
    value = {
        "str": str(tmp), "bytes": str(tmp).encode(), "path": tmp, "root-list": [_root_of(tmp)],
        "root-str": _root_of(tmp), "int-entry": [3], "empty-entry": [" "],
        "dict": {str(tmp): 1},
    }[form]
    with pytest.raises(URDFError, match="package_dirs"):
        read_urdf(urdf, value)


def test_the_mesh_outside_is_refused_without_its_folder_listed(layout):
    tmp, urdf = layout
    with pytest.raises(URDFError, match="outside"):
        read_urdf(urdf, [str(tmp / "robot")])
    info = read_urdf(urdf, [str(tmp / "secret")])  # listed on purpose: allowed
    assert info is not None


def test_the_spec_refuses_a_string_before_any_file_is_read(layout):
    import mobman

    tmp, urdf = layout
    with pytest.raises(RobotSpecError, match="package_dirs"):
        mobman.load_robot({"urdf": str(urdf), "platform": "omni", "end_effector": "a",
                           "package_dirs": "/"})
