"""Every refusal of a bad scene: one line naming the file, the key or node, and why."""

import math

import pytest

import daetissue
from daetissue import SceneError

from conftest import POROUS_BAR, bar_scene, grid_scene

PROTOCOL = {"strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]], "end": 10.0}


def refuse(write_scene, data, expected):
    path = write_scene(data)
    with pytest.raises(SceneError) as info:
        daetissue.load_scene(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(path) + ": "), message
    assert expected in message, message
    return message


def with_law(**changes):
    law = dict(POROUS_BAR, **changes)
    return bar_scene({k: v for k, v in law.items() if v is not None}, PROTOCOL)


def test_unknown_key_in_a_section(write_scene):
    data = bar_scene(POROUS_BAR, PROTOCOL)
    data["protocol"]["finish"] = 3.0
    refuse(write_scene, data, "protocol.finish: unknown key (allowed: breakpoints, columns, "
                              "end, force, force_file, kink, oscillation, phase, probe, "
                              "scale, strain, strain_file)")


def test_unknown_section(write_scene):
    data = bar_scene(POROUS_BAR, PROTOCOL)
    data["material"] = {"k": 1.0}
    refuse(write_scene, data, "material: unknown section")


def test_unknown_law_parameter(write_scene):
    refuse(write_scene, with_law(kappa=1.0),
           "law.kappa: not a parameter of the porous law (allowed: ")


def test_parameter_of_another_law(write_scene):
    refuse(write_scene, with_law(gamma=1.0),
           "law.gamma: not a parameter of the porous law (it belongs to the active law)")


def test_missing_parameter(write_scene):
    refuse(write_scene, with_law(c3=None),
           "law.c3: missing (the porous law needs k, gamma0, c1, c2_plus, c2_minus, c3, P0)")


def test_non_finite_parameter(write_scene):
    path = write_scene(bar_scene(POROUS_BAR, PROTOCOL))
    path.write_text(path.read_text().replace("k = 1.13", "k = nan"))
    with pytest.raises(SceneError, match=r"law\.k: = nan: must be a finite number"):
        daetissue.load_scene(path)


def test_infinite_parameter(write_scene):
    refuse(write_scene, with_law(gamma0=math.inf), "law.gamma0: = inf: must be a finite number")


def test_non_positive_stiffness(write_scene):
    refuse(write_scene, with_law(k=0.0), "law.k: = 0: must be > 0")
    refuse(write_scene, bar_scene({"type": "active", "k": -2.0, "gamma": 1.0}, PROTOCOL),
           "law.k: = -2: must be > 0")


def test_negative_rate(write_scene):
    refuse(write_scene, with_law(c2_minus=-0.001), "law.c2_minus: = -0.001: must be >= 0")
    refuse(write_scene, bar_scene({"type": "active", "k": 1.0, "gamma": -1.0}, PROTOCOL),
           "law.gamma: = -1: must be >= 0")


def test_c2_minus_above_c2_plus(write_scene):
    refuse(write_scene, with_law(c2_minus=0.02),
           "law.c2_minus: = 0.02 exceeds c2_plus = 0.012")


def test_parameter_of_wrong_type(write_scene):
    refuse(write_scene, with_law(k="stiff"), "law.k: must be a number, got 'stiff'")


def test_unknown_law_type(write_scene):
    refuse(write_scene, bar_scene({"type": "viscous", "k": 1.0}, PROTOCOL),
           "law.type: = 'viscous': unknown law")


def test_knots_not_increasing(write_scene):
    data = bar_scene(POROUS_BAR, {"strain": [[0.0, 0.0], [2.0, 0.1], [2.0, 0.0]],
                                  "end": 10.0})
    refuse(write_scene, data, "protocol.strain[2]: knot times must increase "
                              "(t = 2 after t = 2)")


def test_first_knot_not_at_zero(write_scene):
    data = bar_scene(POROUS_BAR, {"strain": [[1.0, 0.0], [2.0, 0.1]], "end": 10.0})
    refuse(write_scene, data, "protocol.strain[0]: starts at t = 1")


def test_end_before_last_knot(write_scene):
    data = bar_scene(POROUS_BAR, {"strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]],
                                  "end": 3.0})
    refuse(write_scene, data, "protocol.end: = 3 is before the last knot (t = 4)")


def test_oscillation_outside_the_protocol(write_scene):
    data = bar_scene(POROUS_BAR, dict(PROTOCOL, oscillation={
        "amplitude": 0.01, "frequency": 0.75, "start": 4.0, "end": 20.0}))
    refuse(write_scene, data, "protocol.oscillation.end: = 20 is after protocol.end = 10")


def test_fixed_and_driven_overlap(write_scene):
    data = grid_scene(POROUS_BAR, PROTOCOL, 3, 3)
    data["boundary"] = {"fixed": "bottom", "driven": [2, 7, 8], "direction": "y"}
    refuse(write_scene, data, "boundary: fixed and driven sets share node 2")


def test_empty_node_set(write_scene):
    data = grid_scene(POROUS_BAR, PROTOCOL, 3, 3)
    data["boundary"] = {"fixed": [], "driven": "top", "direction": "y"}
    refuse(write_scene, data, "boundary.fixed: selects no node")


def test_node_that_does_not_exist(write_scene):
    data = grid_scene(POROUS_BAR, PROTOCOL, 3, 3)
    data["boundary"] = {"fixed": [0, 1, 99], "driven": "top", "direction": "y"}
    refuse(write_scene, data, "boundary.fixed: node 99 does not exist")


def test_unknown_side_name(write_scene):
    data = grid_scene(POROUS_BAR, PROTOCOL, 3, 3)
    data["boundary"]["driven"] = "upper"
    refuse(write_scene, data, "boundary.driven: = 'upper': not a side")


def test_zero_length_bar(write_scene):
    data = bar_scene(POROUS_BAR, PROTOCOL, length=0.0)
    refuse(write_scene, data, "geometry.length: = 0: must be > 0")


def test_bar_of_zero_length_in_a_geometry():
    from daetissue.scene.geometry import Geometry
    import numpy as np
    g = Geometry(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]]),
                 np.array([[0, 1], [1, 2]]))
    with pytest.raises(SceneError, match=r"geometry: bar 1 \(nodes 1-2\) has zero length"):
        g.check("cells.toml")


def test_mechanism_is_refused(write_scene):
    data = grid_scene({"type": "elastic", "k": 1.0}, PROTOCOL, 4, 4, diagonals="none")
    message = refuse(write_scene, data, "is not held: the tangent stiffness at t = 0 "
                                        "is singular (a mechanism)")
    assert "boundary: free node" in message


def test_not_valid_toml(write_scene):
    path = write_scene("[geometry\ntype = 'bar'\n")
    with pytest.raises(SceneError, match="not valid TOML"):
        daetissue.load_scene(path)


def test_missing_file(tmp_path):
    with pytest.raises(SceneError, match="no such scene file"):
        daetissue.load_scene(tmp_path / "nothing.toml")
