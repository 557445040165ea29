"""Drawings: DOT content and a real PNG from the dot program (graphviz-pure when no Graphviz)."""

from conftest import PAPER

from harness.larm import load_larm
from harness.larm.render import dot_program, render_png, to_dot


def test_dot_marks_negative_edges_red_final_states_and_instructions():
    larm = load_larm(str(PAPER / "metaworld.rm")).with_instructions({"u0": "Reach the puck"})
    dot = to_dot(larm)
    assert 'u1 -> u0 [label="not_near_object / -0.20" color=red fontcolor=red]' in dot
    assert 'u0 -> u1 [label="near_object / +0.20" color=black' in dot
    assert "u4 [label=u4 shape=doublecircle]" in dot
    assert "Reach the puck" in dot and "__start -> u0" in dot


def test_undeclared_states_are_drawn_dashed():
    dot = to_dot(load_larm(str(PAPER / "craftium.rm")))
    assert "u4 [label=u4 color=gray40 shape=circle style=dashed]" in dot


def test_png_is_written(tmp_path):
    assert dot_program()
    out = render_png(load_larm(str(PAPER / "doorkey.rm")), tmp_path / "dk.png", "DoorKey")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 2000
