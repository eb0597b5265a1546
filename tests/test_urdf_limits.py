"""URDFs too large or too deep for Pinocchio's recursive parser are refused before it sees them
(a 4000-joint chain used to crash the process); huge-but-legal ones load in bounded time.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from mobman.errors import URDFError
from mobman.robots.urdf_check import MAX_JOINTS, MAX_LINKS, MAX_TREE_DEPTH, read_urdf


def _chain(n: int, kind: str = "fixed", branches: int = 1) -> str:
    inertial = ('<inertial><mass value="0.1"/><inertia ixx="0.001" iyy="0.001" izz="0.001" '
                'ixy="0" ixz="0" iyz="0"/></inertial>')
    links = [f'<link name="base">{inertial}</link>']
    joints = []
    for b in range(branches):
        parent = "base"
        for i in range(n):
            name = f"b{b}l{i}"
            links.append(f'<link name="{name}">{inertial}</link>')
            extra = ('<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/>'
                     if kind == "revolute" else "")
            joints.append(f'<joint name="j{name}" type="{kind}"><parent link="{parent}"/>'
                          f'<child link="{name}"/><origin xyz="0 0 0.01"/>{extra}</joint>')
            parent = name
    return '<robot name="chain">' + "".join(links) + "".join(joints) + "</robot>"


def test_a_deep_chain_is_refused_before_pinocchio() -> None:
    with pytest.raises(URDFError, match=f"deeper than {MAX_TREE_DEPTH} joints"):
        read_urdf(_chain(MAX_TREE_DEPTH + 1))


@pytest.mark.parametrize("what", ["links", "joints"])
def test_too_many_links_or_joints(what) -> None:
    n = (MAX_LINKS if what == "links" else MAX_JOINTS) // 4 + 1
    with pytest.raises(URDFError, match=f"more than the {MAX_LINKS}"):
        read_urdf(_chain(n, branches=4))  # 4 shallow branches: too many, not too deep


def test_the_crashing_chain_gives_an_error_not_a_crash() -> None:
    """The 4000-fixed-joint chain of the hostile tests, loaded in a child process with time and
    memory limits: an error message and exit code 2, never a signal.
    """
    code = textwrap.dedent(f"""
        import resource, sys
        resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))
        sys.path.insert(0, {str(__file__.rsplit('/', 1)[0])!r})
        from test_urdf_limits import _chain
        import mobman
        try:
            mobman.load_robot({{"urdf": _chain(4000), "platform": "unicycle",
                                "end_effector": "b0l3999", "platform_body": {{"mass": 10.0}}}})
        except mobman.MobmanError as exc:
            print("refused:", exc)
            sys.exit(2)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2, (out.returncode, out.stderr[-2000:])
    assert "refused:" in out.stdout and "more than the" in out.stdout


def test_a_large_legal_robot_loads() -> None:
    info = read_urdf(_chain(MAX_TREE_DEPTH, kind="revolute"))
    assert len(info.joints) == MAX_TREE_DEPTH
