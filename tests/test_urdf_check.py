"""Tests of mobman.robots.urdf_check: hostile URDFs are refused before Pinocchio sees them."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mobman.errors import URDFError
from mobman.robots.urdf_check import (
    _INERTIA_KEYS,
    MAX_URDF_BYTES,
    MAX_XML_DEPTH,
    UrdfInfo,
    check_model_inertias,
    example_robot_data_package_dir,
    read_urdf,
)

# ------------------------------------------------------------------------- helpers

INERTIAL = (
    '<inertial><mass value="1"/>'
    '<inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial>'
)
LIMIT = '<limit lower="-1" upper="1" effort="10" velocity="2"/>'


def inertial(mass="1", ixx="1", iyy="1", izz="1", ixy="0", ixz="0", iyz="0", origin=""):
    return (
        f'<inertial>{origin}<mass value="{mass}"/><inertia ixx="{ixx}" iyy="{iyy}" '
        f'izz="{izz}" ixy="{ixy}" ixz="{ixz}" iyz="{iyz}"/></inertial>'
    )


def link(name, body=INERTIAL):
    return f'<link name="{name}">{body}</link>'


def joint(name, parent, child, jtype="revolute", body=LIMIT):
    return (
        f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/>'
        f'<child link="{child}"/>{body}</joint>'
    )


def robot(*parts, name="r"):
    return f'<robot name="{name}">' + "".join(parts) + "</robot>"


def two_links(link_a_body=INERTIAL, joint_body=LIMIT, jtype="revolute"):
    """Robot base --j--> a."""
    return robot(link("base"), link("a", link_a_body), joint("j", "base", "a", jtype, joint_body))


def mesh_link(filename, name="a"):
    return link(
        name,
        INERTIAL + f'<visual><geometry><mesh filename="{filename}"/></geometry></visual>',
    )


def mesh_robot(filename):
    return robot(link("base"), mesh_link(filename), joint("j", "base", "a"))


# String cases that must be refused; each is also fed to the "never reaches
# pinocchio" test.  id -> (xml, regex the problem must match)
HOSTILE: dict[str, tuple[str, str]] = {
    "malformed_xml": ('<robot name="r"><link name="a"></robot>', "malformed XML"),
    "not_xml_at_all": ("<<<>>>", "malformed XML"),
    "not_a_robot_root": ('<sdf name="r"><link name="a"/></sdf>', "root element must be <robot>"),
    "robot_without_name": ('<robot><link name="a"/></robot>', "no name"),
    "no_links": ('<robot name="r"/>', "no <link>"),
    "joint_missing_child_link": (
        robot(link("base"), joint("j", "base", "ghost")),
        "child link 'ghost' does not exist",
    ),
    "joint_missing_parent_link": (
        robot(link("a"), joint("j", "ghost", "a")),
        "parent link 'ghost' does not exist",
    ),
    "duplicate_link": (robot(link("a"), link("a")), "duplicate link name 'a'"),
    "duplicate_joint": (
        robot(link("b"), link("a"), link("c"), joint("j", "b", "a"), joint("j", "b", "c")),
        "duplicate joint name 'j'",
    ),
    "two_roots": (robot(link("a"), link("b")), r"2 root links \['a', 'b'\]"),
    "link_with_two_parents": (
        robot(link("b"), link("a"), link("c"), joint("j1", "b", "c"), joint("j2", "a", "c")),
        "kinematic loop: link 'c' is the child of both joint 'j1' and joint 'j2'",
    ),
    "cycle_off_the_root": (
        robot(
            link("base"),
            link("a"),
            link("b"),
            joint("j0", "base", "a"),
            joint("j1", "b", "b2"),
            link("b2"),
            joint("j2", "b2", "b"),
        ),
        "kinematic loop",
    ),
    "self_loop": (robot(link("a"), joint("j", "a", "a")), "parent and child are the same"),
    "bad_joint_type": (two_links(jtype="ball"), "invalid type 'ball'"),
    "nan_mass": (two_links(inertial(mass="nan")), r"<mass> attribute 'value': 'nan' is not"),
    "inf_mass": (two_links(inertial(mass="inf")), r"'inf' is not a finite decimal"),
    "overflowing_mass": (two_links(inertial(mass="1e400")), "overflows to a non-finite"),
    "negative_mass": (two_links(inertial(mass="-1")), "negative mass -1.0"),
    "mass_zero_nonzero_inertia": (two_links(inertial(mass="0")), "mass is 0 but the inertia"),
    "nan_inertia": (two_links(inertial(ixy="NaN")), "attribute 'ixy': 'NaN'"),
    "missing_inertia_attribute": (
        two_links('<inertial><mass value="1"/><inertia ixx="1" iyy="1" izz="1"/></inertial>'),
        "attribute 'ixy': missing",
    ),
    "missing_mass": (two_links("<inertial/>"), "exactly one <mass>"),
    "triangle_inequality": (
        two_links(inertial(ixx="1", iyy="1", izz="3")),
        r"triangle inequality: principal moments 1.0 \+ 1.0 < 3.0",
    ),
    "non_psd_inertia": (
        two_links(inertial(ixx="1", iyy="1", izz="1", ixy="2")),
        "not positive semi-definite",
    ),
    "negative_diagonal_inertia": (
        two_links(inertial(ixx="-1", iyy="1", izz="1")),
        "not positive semi-definite",
    ),
    "missing_velocity_limit": (
        two_links(joint_body='<limit lower="-1" upper="1" effort="1"/>'),
        "missing velocity limit",
    ),
    "zero_velocity_limit": (
        two_links(joint_body='<limit lower="-1" upper="1" effort="1" velocity="0"/>'),
        "velocity 0.0 must be positive",
    ),
    "missing_lower_limit": (
        two_links(joint_body='<limit upper="1" effort="1" velocity="1"/>'),
        "missing lower limit",
    ),
    "lower_above_upper": (
        two_links(joint_body='<limit lower="1" upper="-1" effort="1" velocity="1"/>'),
        r"lower 1.0 > upper -1.0",
    ),
    "revolute_without_limit": (two_links(joint_body=""), "revolute joint needs a <limit>"),
    "prismatic_without_limit": (
        two_links(joint_body="", jtype="prismatic"),
        "prismatic joint needs a <limit>",
    ),
    "zero_axis": (two_links(joint_body=LIMIT + '<axis xyz="0 0 0"/>'), "is \\(nearly\\) zero"),
    "two_number_axis": (two_links(joint_body=LIMIT + '<axis xyz="0 1"/>'), "must be 3 numbers"),
    "underscore_number": (
        two_links(joint_body=LIMIT + '<origin xyz="1_000 0 0"/>'),
        "'1_000' is not a finite decimal",
    ),
    "hex_number": (
        two_links(joint_body=LIMIT + '<origin rpy="0x10 0 0"/>'),
        "'0x10' is not a finite decimal",
    ),
    "nan_origin": (
        two_links(joint_body=LIMIT + '<origin xyz="0 nan 0"/>'),
        "<origin> attribute 'xyz'",
    ),
    "mimic_missing_joint": (
        two_links(joint_body=LIMIT + '<mimic joint="ghost"/>'),
        "mimicked joint 'ghost' does not exist",
    ),
    "file_url_mesh": (mesh_robot("file:///etc/passwd.stl"), "URL scheme 'file' is not allowed"),
    "http_url_mesh": (mesh_robot("http://example.com/a.stl"), "URL scheme 'http'"),
    "package_mesh_without_dirs": (mesh_robot("package://pkg/a.stl"), "no package_dirs"),
    "relative_mesh_in_string": (mesh_robot("meshes/a.stl"), "needs package_dirs"),
    "absolute_mesh_outside": (mesh_robot("/etc/passwd"), "absolute path outside"),
    "negative_box": (
        robot(link("a", '<visual><geometry><box size="1 -1 1"/></geometry></visual>')),
        "'size' must be 3 positive",
    ),
    "unknown_shape": (
        robot(link("a", "<visual><geometry><torus/></geometry></visual>")),
        "unknown shape <torus>",
    ),
    "material_without_name": (
        robot(link("a", '<visual><geometry><sphere radius="1"/></geometry><material/></visual>')),
        "<material> without a name",
    ),
    "bad_rgba": (
        robot(
            link(
                "a",
                '<visual><geometry><sphere radius="1"/></geometry>'
                '<material name="m"><color rgba="1 0 nan 1"/></material></visual>',
            )
        ),
        "<color> attribute 'rgba'",
    ),
    "texture_outside_roots": (
        robot(link("a"), '<material name="m"><texture filename="/etc/x.png"/></material>'),
        "<texture> filename '/etc/x.png': absolute path outside",
    ),
    "nan_lower_on_continuous": (
        two_links(jtype="continuous", joint_body='<limit lower="nan" effort="1" velocity="1"/>'),
        "attribute 'lower': 'nan'",
    ),
    "safety_controller_without_k_velocity": (
        two_links(joint_body=LIMIT + '<safety_controller k_position="1"/>'),
        "missing k_velocity",
    ),
    "doctype_internal_entity": (
        '<!DOCTYPE robot [<!ENTITY n "r">]><robot name="&n;"><link name="a"/></robot>',
        "DOCTYPE",
    ),
    "deep_nesting": (
        robot(link("a") + "<x>" * (MAX_XML_DEPTH + 5) + "</x>" * (MAX_XML_DEPTH + 5)),
        "nested deeper than",
    ),
}


@pytest.fixture
def no_pinocchio(monkeypatch):
    """Make every pinocchio URDF entry point fail the test if reached."""

    def forbidden(*args, **kwargs):
        raise AssertionError("pinocchio was reached with hostile input")

    for name in (
        "buildModelFromXML",
        "buildModelFromUrdf",
        "buildModel",
        "buildGeomFromUrdfString",
        "buildGeomFromUrdf",
        "buildModelsFromUrdf",
    ):
        if hasattr(pin, name):
            monkeypatch.setattr(pin, name, forbidden)


@pytest.mark.parametrize("case", list(HOSTILE), ids=list(HOSTILE))
def test_hostile_string_is_refused_before_pinocchio(case, no_pinocchio):
    """Each hostile case raises URDFError naming the source and problem; pinocchio unused."""
    xml, match = HOSTILE[case]
    with pytest.raises(URDFError, match=match) as err:
        read_urdf(xml)
    assert err.value.source == "<string>"
    assert str(err.value).startswith("<string>: ")


# ------------------------------------------------------------------ file fixtures


@pytest.fixture
def tree(tmp_path):
    """A package dir with one mesh, a URDF dir, and a secret outside both."""
    pkgs = tmp_path / "pkgs"
    (pkgs / "pkg" / "meshes").mkdir(parents=True)
    (pkgs / "pkg" / "meshes" / "a.stl").write_text("solid a\nendsolid a\n")
    (pkgs / "pkg" / "meshes" / "a.ply").write_text("ply\n")
    urdf_dir = tmp_path / "robot"
    (urdf_dir / "meshes").mkdir(parents=True)
    (urdf_dir / "meshes" / "b.STL").write_text("solid b\nendsolid b\n")
    secret = tmp_path / "secret"
    secret.mkdir()
    (secret / "s.stl").write_text("solid TOPSECRET\nendsolid\n")
    return pkgs, urdf_dir, secret


def write_urdf(urdf_dir: Path, xml: str) -> Path:
    path = urdf_dir / "robot.urdf"
    path.write_text(xml)
    return path


def test_package_mesh_resolves_to_absolute_path(tree):
    pkgs, _, _ = tree
    info = read_urdf(mesh_robot("package://pkg/meshes/a.stl"), [pkgs])
    expected = (pkgs / "pkg" / "meshes" / "a.stl").resolve()
    assert info.meshes == [expected]
    assert f'filename="{expected}"' in info.xml
    assert "package://" not in info.xml


def test_first_existing_package_dir_wins(tree, tmp_path):
    pkgs, _, _ = tree
    empty = tmp_path / "empty"
    empty.mkdir()
    info = read_urdf(mesh_robot("package://pkg/meshes/a.stl"), [empty, pkgs])
    assert info.meshes == [(pkgs / "pkg" / "meshes" / "a.stl").resolve()]


def test_relative_mesh_resolves_against_urdf_dir(tree):
    _, urdf_dir, _ = tree
    path = write_urdf(urdf_dir, mesh_robot("meshes/b.STL"))
    info = read_urdf(path)
    assert info.source == str(path)
    assert info.meshes == [(urdf_dir / "meshes" / "b.STL").resolve()]


def test_missing_mesh_file(tree):
    pkgs, urdf_dir, _ = tree
    with pytest.raises(URDFError, match="not found"):
        read_urdf(mesh_robot("package://pkg/meshes/nope.stl"), [pkgs])
    path = write_urdf(urdf_dir, mesh_robot("meshes/nope.stl"))
    with pytest.raises(URDFError, match="mesh file not found") as err:
        read_urdf(path)
    assert err.value.source == str(path)
    # without mesh checks the path is still resolved (and still confined)
    info = read_urdf(path, check_meshes=False)
    assert info.meshes == [(urdf_dir / "meshes" / "nope.stl").resolve()]


def test_file_url_mesh_is_refused(tree):
    pkgs, _, secret = tree
    with pytest.raises(URDFError, match="URL scheme 'file'"):
        read_urdf(mesh_robot(f"file://{secret / 's.stl'}"), [pkgs])


def test_absolute_mesh_outside_roots(tree):
    pkgs, urdf_dir, secret = tree
    path = write_urdf(urdf_dir, mesh_robot(str(secret / "s.stl")))
    with pytest.raises(URDFError, match="absolute path outside the allowed roots"):
        read_urdf(path, [pkgs])
    # an absolute path inside a package dir is fine
    inside = pkgs / "pkg" / "meshes" / "a.stl"
    assert read_urdf(mesh_robot(str(inside)), [pkgs]).meshes == [inside.resolve()]


def test_dotdot_escape_from_package_dir(tree):
    pkgs, _, _ = tree
    with pytest.raises(URDFError, match="outside the package dir"):
        read_urdf(mesh_robot("package://pkg/../../secret/s.stl"), [pkgs])


def test_dotdot_escape_from_urdf_dir(tree):
    _, urdf_dir, _ = tree
    path = write_urdf(urdf_dir, mesh_robot("../secret/s.stl"))
    with pytest.raises(URDFError, match="outside the allowed roots"):
        read_urdf(path)


def test_symlink_escape_from_package_dir(tree):
    pkgs, _, secret = tree
    os.symlink(secret / "s.stl", pkgs / "pkg" / "meshes" / "link.stl")
    with pytest.raises(URDFError, match="outside the package dir"):
        read_urdf(mesh_robot("package://pkg/meshes/link.stl"), [pkgs])


def test_unsupported_mesh_extension(tree):
    pkgs, _, _ = tree
    with pytest.raises(URDFError, match=r"unsupported file type '\.ply'"):
        read_urdf(mesh_robot("package://pkg/meshes/a.ply"), [pkgs])


def dae_text(ref: str) -> str:
    return textwrap.dedent(f"""\
        <?xml version="1.0" encoding="utf-8"?>
        <COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
          <library_images><image id="img"><init_from>{ref}</init_from></image></library_images>
          <library_effects><effect id="e"><profile_COMMON><newparam sid="s"><surface
            type="2D"><init_from>img</init_from></surface></newparam></profile_COMMON>
          </effect></library_effects>
        </COLLADA>
        """)


@pytest.mark.parametrize(
    ("ref", "match"),
    [
        ("/etc/passwd", "absolute texture paths are not allowed"),
        ("file:///etc/passwd", "texture URLs are not allowed"),
        ("http://example.com/t.png", "texture URLs are not allowed"),
        ("../../../secret/s.stl", "outside the allowed roots"),
    ],
    ids=["absolute", "file_url", "http_url", "dotdot"],
)
def test_collada_with_outside_texture_is_refused(tree, ref, match):
    pkgs, _, _ = tree
    (pkgs / "pkg" / "meshes" / "t.dae").write_text(dae_text(ref))
    with pytest.raises(URDFError, match=match):
        read_urdf(mesh_robot("package://pkg/meshes/t.dae"), [pkgs])


def test_collada_texture_inside_roots_is_accepted(tree):
    pkgs, _, _ = tree
    (pkgs / "pkg" / "meshes" / "t.dae").write_text(dae_text("textures/t.png"))
    info = read_urdf(mesh_robot("package://pkg/meshes/t.dae"), [pkgs])
    assert info.meshes[0].name == "t.dae"


def test_collada_with_doctype_is_refused(tree):
    pkgs, _, secret = tree
    text = f'<!DOCTYPE C [<!ENTITY x SYSTEM "file://{secret}/s.stl">]>' + dae_text("&x;")
    text = text.replace('<?xml version="1.0" encoding="utf-8"?>\n', "")
    (pkgs / "pkg" / "meshes" / "t.dae").write_text(text)
    with pytest.raises(URDFError, match="COLLADA file has a <!DOCTYPE>"):
        read_urdf(mesh_robot("package://pkg/meshes/t.dae"), [pkgs])


# ------------------------------------------------------------------ XML attacks

_OPENED: list[str] = []


def _audit(event, args):
    if event == "open" and args and "TOPSECRET" in str(args[0]):
        _OPENED.append(str(args[0]))


sys.addaudithook(_audit)


@pytest.mark.parametrize(
    "template",
    [
        '<!DOCTYPE robot [<!ENTITY s SYSTEM "file://{p}">]><robot name="&s;"><link name="a"/>'
        "</robot>",
        '<!DOCTYPE robot [<!ENTITY s SYSTEM "{p}">]><robot name="r"><link name="&s;"/></robot>',
        '<!DOCTYPE robot [<!ENTITY % s SYSTEM "file://{p}"> %s;]><robot name="r"/>',
        '<!DOCTYPE robot SYSTEM "file://{p}"><robot name="r"><link name="a"/></robot>',
    ],
    ids=["general_entity", "relative_entity", "parameter_entity", "external_dtd"],
)
def test_external_entity_is_never_read(tmp_path, capfd, template):
    secret_dir = tmp_path / "TOPSECRET"
    secret_dir.mkdir()
    secret = secret_dir / "passwd"
    secret.write_text("the-secret-value-42")
    xml = template.format(p=secret)
    _OPENED.clear()
    with pytest.raises(URDFError, match="DOCTYPE") as err:
        read_urdf(xml)
    path = write_urdf(tmp_path, xml)
    with pytest.raises(URDFError, match="DOCTYPE") as err_file:
        read_urdf(path)
    out, errout = capfd.readouterr()
    for text in (str(err.value), str(err_file.value), out, errout):
        assert "the-secret-value-42" not in text
    assert _OPENED == []


def test_billion_laughs_raises_fast():
    lol = ['<!ENTITY lol "lol">']
    for i in range(1, 10):
        prev = f"&lol{i - 1 if i > 1 else ''};"
        lol.append(f'<!ENTITY lol{i} "{prev * 10}">')
    xml = f'<?xml version="1.0"?><!DOCTYPE robot [{"".join(lol)}]><robot name="&lol9;"/>'
    t0 = time.perf_counter()
    with pytest.raises(URDFError, match="DOCTYPE"):
        read_urdf(xml)
    assert time.perf_counter() - t0 < 1.0


def test_oversized_text():
    xml = '<robot name="r"><link name="a"/>' + " " * MAX_URDF_BYTES + "</robot>"
    t0 = time.perf_counter()
    with pytest.raises(URDFError, match="text too large"):
        read_urdf(xml)
    assert time.perf_counter() - t0 < 1.0


def test_oversized_file_is_not_read(tmp_path):
    path = tmp_path / "huge.urdf"
    with open(path, "wb") as f:
        f.truncate(MAX_URDF_BYTES + 1)  # sparse: reading it would be slow, stat is not
    with pytest.raises(URDFError, match="file too large") as err:
        read_urdf(path)
    assert err.value.source == str(path)


def test_special_files_are_refused(tmp_path):
    with pytest.raises(URDFError, match="cannot open"):
        read_urdf(tmp_path / "missing.urdf")
    with pytest.raises(URDFError, match="not a regular file"):
        read_urdf(tmp_path)
    fifo = tmp_path / "fifo.urdf"
    os.mkfifo(fifo)
    with pytest.raises(URDFError, match="not a regular file"):  # would hang if opened
        read_urdf(fifo)


# ------------------------------------------------------------------ accepted input


def test_sanitised_xml_and_parsed_values():
    xml = '<?xml version="1.0"?>\n<!-- comment -->\n' + robot(
        link("base", ""),
        link("a", inertial("2", "1", "2", "2.5", origin='<origin xyz="0.1 0 0"/>')),
        joint("j", "base", "a", body=LIMIT + '<axis xyz="0 0 2"/><origin xyz="1 2 3"/>'),
        link("tip", inertial("0", "0", "0", "0")),
        joint("f", "a", "tip", "fixed", '<axis xyz="0 0 0"/>'),
    )
    info = read_urdf(xml)
    assert isinstance(info, UrdfInfo)
    assert info.robot_name == "r" and info.root_link == "base"
    assert list(info.links) == ["base", "a", "tip"] and info.links["base"] is None
    a = info.links["a"]
    assert a.mass == 2.0 and np.array_equal(a.com_xyz, [0.1, 0, 0])
    assert np.array_equal(a.inertia, np.diag([1.0, 2.0, 2.5]))
    j = info.joints["j"]
    assert np.array_equal(j.axis, [0, 0, 1]) and np.array_equal(j.origin_xyz, [1, 2, 3])
    assert (j.lower, j.upper, j.velocity, j.effort) == (-1.0, 1.0, 2.0, 10.0)
    assert info.joints["f"].lower is None and info.joints["f"].velocity is None
    assert "<!--" not in info.xml and "DOCTYPE" not in info.xml
    assert 'xyz="0.0 0.0 1.0"' in info.xml  # normalised for pinocchio too
    with pytest.raises(ValueError):
        a.inertia[0, 0] = 5.0  # read-only


def test_other_joint_types_are_accepted():
    """continuous (no limit), planar (with normal), floating: valid and buildable."""
    xml = robot(
        link("base"),
        link("a"),
        link("b"),
        link("c"),
        joint("j1", "base", "a", "continuous", ""),
        joint("j2", "a", "b", "planar", '<axis xyz="0 0 1"/>'),
        joint("j3", "b", "c", "floating", ""),
    )
    info = read_urdf(xml)
    assert [j.type for j in info.joints.values()] == ["continuous", "planar", "floating"]
    model = pin.buildModelFromXML(info.xml)
    assert model.nq == 2 + 4 + 7
    check_model_inertias(info, model)


def test_mimic_is_recorded():
    xml = robot(
        link("base"),
        link("a"),
        link("b"),
        joint("j1", "base", "a"),
        joint("j2", "base", "b", body=LIMIT + '<mimic joint="j1" multiplier="-2"/>'),
    )
    mimic = read_urdf(xml).joints["j2"].mimic
    assert (mimic.joint, mimic.multiplier, mimic.offset) == ("j1", -2.0, 0.0)


ERD_ROBOTS = [
    "tiago_description/robots/tiago.urdf",
    "ur_description/urdf/ur5_robot.urdf",
    "panda_description/urdf/panda.urdf",
    "kinova_description/robots/kinova.urdf",
    "z1_description/urdf/z1.urdf",
]


@pytest.mark.parametrize("subpath", ERD_ROBOTS, ids=[p.split("/")[0] for p in ERD_ROBOTS])
def test_example_robot_data_robots_pass(subpath):
    """Real robots pass with mesh checks; pinocchio builds the same model from info.xml."""
    pkg_dir = example_robot_data_package_dir()
    path = pkg_dir / "example-robot-data" / "robots" / subpath
    info = read_urdf(path, [pkg_dir], check_meshes=True)
    assert info.meshes and all(m.is_file() and pkg_dir in m.parents for m in info.meshes)
    assert "package://" not in info.xml
    model = pin.buildModelFromXML(info.xml)
    reference = pin.buildModelFromUrdf(str(path))
    assert model.nq == reference.nq and model.nv == reference.nv
    for a, b in zip(model.inertias, reference.inertias, strict=True):
        np.testing.assert_allclose(a.toDynamicParameters(), b.toDynamicParameters())
    check_model_inertias(info, model)
    check_model_inertias(info, pin.buildModelFromXML(info.xml, pin.JointModelFreeFlyer()))
    geom = pin.buildGeomFromUrdfString(model, info.xml, pin.VISUAL)  # no package_dirs needed
    assert geom.ngeoms > 0


# ------------------------------------------------------------------ model inertias


def merged_robot_xml():
    """base --revolute j--> a --fixed f (offset, rotated)--> b."""
    return robot(
        link("base", inertial("5", "1", "1", "1")),
        link("a", inertial("2", "0.1", "0.2", "0.25", origin='<origin xyz="0.1 0 0"/>')),
        link("b", inertial("3", "0.3", "0.3", "0.5", origin='<origin xyz="0 0.2 0"/>')),
        joint("j", "base", "a", body=LIMIT + '<origin xyz="0 0 1"/>'),
        joint("f", "a", "b", "fixed", '<origin xyz="0 0 0.5" rpy="0 0 1.5707963267948966"/>'),
    )


def test_check_model_inertias_matches_closed_form():
    """The merged body of j: masses add, com is mass-weighted, parallel-axis theorem."""
    info = read_urdf(merged_robot_xml())
    model = pin.buildModelFromXML(info.xml)
    check_model_inertias(info, model)
    body = model.inertias[model.getJointId("j")]
    com_a = np.array([0.1, 0, 0])
    com_b = np.array([-0.2, 0, 0.5])  # (0, 0.2, 0) rotated by +90 deg about z, then offset
    com = (2 * com_a + 3 * com_b) / 5
    Rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])

    def shift(m, c):
        d = c - com
        return m * (d @ d * np.eye(3) - np.outer(d, d))

    inertia = (
        np.diag([0.1, 0.2, 0.25])
        + shift(2, com_a)
        + Rz @ np.diag([0.3, 0.3, 0.5]) @ Rz.T
        + shift(3, com_b)
    )
    assert body.mass == pytest.approx(5.0)
    np.testing.assert_allclose(body.lever, com, atol=1e-12)
    np.testing.assert_allclose(body.inertia, inertia, atol=1e-12)


def test_check_model_inertias_fails_on_parsed_mismatch():
    info = read_urdf(merged_robot_xml())
    model = pin.buildModelFromXML(info.xml)
    links = dict(info.links)
    links["b"] = dataclasses.replace(links["b"], mass=3.5)
    with pytest.raises(URDFError, match=r"joint 'j' \(links \['a', 'b'\]\)"):
        check_model_inertias(dataclasses.replace(info, links=links), model)


def test_check_model_inertias_fails_on_altered_model():
    info = read_urdf(merged_robot_xml())
    model = pin.buildModelFromXML(info.xml)
    model.inertias[0] = pin.Inertia(5.0, np.zeros(3), 1.5 * np.eye(3))  # base inertia changed
    with pytest.raises(URDFError, match=r"links \['base'\]"):
        check_model_inertias(info, model)


def test_check_model_inertias_fails_on_missing_link():
    info = read_urdf(merged_robot_xml())
    other = pin.buildModelFromXML(read_urdf(two_links()).xml)
    with pytest.raises(URDFError, match="link 'b' has no body frame"):
        check_model_inertias(info, other)


def test_urdfdom_silent_drop_is_caught():
    """urdfdom silently drops a NaN inertial; check_model_inertias notices (subprocess)."""
    good = two_links(inertial(mass="2"))
    bad = good.replace('<mass value="2"/>', '<mass value="nan"/>')
    code = textwrap.dedent(f"""
        import json, pinocchio as pin
        from mobman.errors import URDFError
        from mobman.robots.urdf_check import read_urdf, check_model_inertias
        model = pin.buildModelFromXML({bad!r})   # urdfdom drops the inertial
        try:
            check_model_inertias(read_urdf({good!r}), model)
            print(json.dumps("passed"))
        except URDFError as exc:
            print(json.dumps(str(exc)))
        """)
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env
    )
    assert proc.returncode == 0, proc.stderr
    message = json.loads(proc.stdout.strip().splitlines()[-1])
    assert "links ['a']" in message and "mass 0.0 kg" in message


# ------------------------------------------------------------------ properties

angles = st.floats(-np.pi, np.pi)
lengths = st.floats(-1.0, 1.0)
moments = st.floats(1e-3, 1.0)


@settings(max_examples=25, deadline=None)
@given(
    mass=st.floats(0.1, 10.0),
    second=st.tuples(moments, moments, moments),
    rpy=st.tuples(angles, angles, angles),
    com=st.tuples(lengths, lengths, lengths),
    offset=st.tuples(lengths, lengths, lengths),
    offset_rpy=st.tuples(angles, angles, angles),
)
def test_physical_inertias_round_trip(mass, second, rpy, com, offset, offset_rpy):
    """Any inertia from real second moments is accepted, parsed exactly, and matches
    Pinocchio's merged body; pushing one moment past the triangle bound is refused."""
    a, b, c = second  # principal second moments (int x^2 dm etc.) >= 0
    R = pin.rpy.rpyToMatrix(*rpy)
    inertia = R @ np.diag([b + c, a + c, a + b]) @ R.T
    vals = {k: repr(float(inertia[i, j])) for k, i, j in _INERTIA_KEYS}  # URDF attribute names
    xyz = " ".join(map(repr, com))
    xml = robot(
        link("base"),
        link("a", inertial(repr(mass), **vals, origin=f'<origin xyz="{xyz}"/>')),
        link("b", inertial(repr(mass), **vals)),
        joint("j", "base", "a"),
        joint(
            "f",
            "a",
            "b",
            "fixed",
            f'<origin xyz="{" ".join(map(repr, offset))}" '
            f'rpy="{" ".join(map(repr, offset_rpy))}"/>',
        ),
    )
    info = read_urdf(xml)
    assert info.links["a"].mass == mass
    upper = np.triu(inertia)
    np.testing.assert_array_equal(info.links["a"].inertia, upper + np.triu(upper, 1).T)
    check_model_inertias(info, pin.buildModelFromXML(info.xml))
    big = dict(vals, izz=repr(float(inertia[0, 0] + inertia[1, 1]) * 1.01 + 1e-3))
    with pytest.raises(URDFError, match="triangle inequality|positive semi-definite"):
        read_urdf(two_links(inertial(repr(mass), **big)))
