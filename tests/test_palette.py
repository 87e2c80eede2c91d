"""One palette: the console's colours are named in ``widgets/style.py`` and nowhere else in
``widgets/`` or ``app/``, and an interface has the same colour in the console and in the
report's figures (``core/palette.py``, which both layers read).

The guard is a source scan (the AST of every module): a hex colour in a string, a CSS colour
function (``rgb(``...), an SVG/CSS colour name as a style value or a whole string, ``QColor``
built from numbers, ``Qt.GlobalColor`` and pyqtgraph's one-letter colour codes."""

from __future__ import annotations

import ast
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PALETTE_MODULE = ROOT / "widgets" / "style.py"

HEX = re.compile(r"(?<![\w&])#(?:[0-9a-fA-F]{8}|[0-9a-fA-F]{6}|[0-9a-fA-F]{3,4})(?![\w])")
CSS_FUNCTION = re.compile(r"\b(?:rgba?|hsla?|hsva?)\s*\(", re.IGNORECASE)
# A CSS property given a literal word: "color: white", "background: red" (a placeholder such as
# "{style.OK_COLOR}" is not a word).
CSS_VALUE = re.compile(
    r"\b(?:color|background(?:-color)?|border(?:-[a-z]+)*|selection-[a-z-]+|"
    r"alternate-background-color|gridline-color)\s*:\s*(?:\d+px\s+\w+\s+)?([a-z]+)\b",
    re.IGNORECASE,
)
# Not colours, though CSS allows them where a colour may stand.
CSS_KEYWORDS = {"none", "transparent", "inherit", "initial", "solid", "dashed", "dotted", "bold"}
PG_CODES = set("rgbcmykw")
PG_COLOR_CALLS = {
    "mkPen",
    "mkBrush",
    "mkColor",
    "setConfigOptions",
    "setBackground",
    "setForeground",
}
PG_COLOR_KEYWORDS = {
    "color",
    "background",
    "foreground",
    "pen",
    "brush",
    "fillBrush",
    "symbolBrush",
}
QCOLOR_FROM_NUMBERS = {
    "QColor",
    "fromRgb",
    "fromRgbF",
    "fromHsv",
    "fromHsvF",
    "fromHsl",
    "fromHslF",
}


def _color_names() -> set[str]:
    from PySide6.QtGui import QColor  # a static list: no QApplication needed

    return {name.lower() for name in QColor.colorNames()} - CSS_KEYWORDS


def _docstring_nodes(tree: ast.AST) -> set[int]:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                out.add(id(body[0].value))
    return out


def _call_name(node: ast.Call) -> str:
    f = node.func
    return f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""


def _is_number(node: ast.expr) -> bool:
    if isinstance(node, ast.UnaryOp):
        node = node.operand
    return isinstance(node, ast.Constant) and isinstance(node.value, int | float)


def hard_coded_colours(source: str, names: set[str]) -> Iterator[tuple[int, str]]:
    """(line, what) for each colour written as a value in ``source``."""
    tree = ast.parse(source)
    docstrings = _docstring_nodes(tree)
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            if id(node) in docstrings:
                continue
            text = node.value
            for m in HEX.finditer(text):
                yield node.lineno, m.group(0)
            for m in CSS_FUNCTION.finditer(text):
                yield node.lineno, m.group(0)
            for m in CSS_VALUE.finditer(text):
                if m.group(1).lower() in names:
                    yield node.lineno, m.group(0)
            if text.strip().lower() in names:
                yield node.lineno, repr(text)
        elif isinstance(node, ast.Attribute) and node.attr == "GlobalColor":
            yield node.lineno, "Qt.GlobalColor"
        elif isinstance(node, ast.Call):
            name = _call_name(node)
            if name in QCOLOR_FROM_NUMBERS and node.args and all(map(_is_number, node.args)):
                yield node.lineno, f"{name}({', '.join(ast.unparse(a) for a in node.args)})"
            if name in PG_COLOR_CALLS:
                values = [
                    *node.args,
                    *(k.value for k in node.keywords if k.arg in PG_COLOR_KEYWORDS),
                ]
                for v in values:
                    if isinstance(v, ast.Constant) and v.value in PG_CODES:
                        yield node.lineno, f"{name}(... {v.value!r} ...)"
                    if isinstance(v, ast.Tuple) and v.elts and all(map(_is_number, v.elts)):
                        yield node.lineno, f"{name}(... {ast.unparse(v)} ...)"


def _modules() -> list[Path]:
    files = sorted((ROOT / "widgets").rglob("*.py")) + sorted((ROOT / "app").rglob("*.py"))
    return [f for f in files if f != PALETTE_MODULE]


def test_no_widget_or_app_module_hard_codes_a_colour() -> None:
    names = _color_names()
    found = [
        f"{path.relative_to(ROOT)}:{line}: {what}"
        for path in _modules()
        for line, what in hard_coded_colours(path.read_text(encoding="utf-8"), names)
    ]
    assert not found, "colours outside widgets/style.py (name a role there):\n" + "\n".join(found)


@pytest.mark.parametrize(
    "snippet",
    [
        'label.setStyleSheet("color: #a05a00;")',
        "pen = QPen(QColor('#fff'))",
        'c = QColor("#80ff0000")',
        'w.setStyleSheet(f"background: {x}; color: white; padding: 2px;")',
        'w.setStyleSheet("QPushButton { border: 1px solid gray; }")',
        'p.setBrush(QColor("red"))',
        "p.fillRect(r, QColor(0, 0, 0))",
        "c = QColor.fromRgb(10, 20, 30)",
        "p.setPen(Qt.GlobalColor.white)",
        'pg.setConfigOptions(background="w", foreground="k")',
        "pen = pg.mkPen((255, 0, 0), width=2)",
        'sheet = "background: rgba(0, 0, 0, 40);"',
        'COLOURS = {"ok": "#1b7f3b"}',
    ],
)
def test_the_scan_finds_each_kind_of_hard_coded_colour(snippet: str) -> None:
    assert list(hard_coded_colours(snippet, _color_names())), snippet


@pytest.mark.parametrize(
    "snippet",
    [
        'label.setStyleSheet(f"color: {style.WARN_COLOR}; font-weight: bold;")',
        "p.fillRect(r, QColor(style.BACKGROUND))",
        'print("# a comment-like line: #1 of 3")',
        "bar = f\"[{'#' * fill}{'.' * rest}]\"",
        'w.setStyleSheet("QCheckBox { spacing: 10px; border: none; }")',
        'x = "the red team"  # a word in a sentence is no colour',
        '"""Docstring: blue connected, #ffffff background."""',
    ],
)
def test_the_scan_leaves_palette_uses_and_plain_text_alone(snippet: str) -> None:
    assert not list(hard_coded_colours(snippet, _color_names())), snippet


def test_an_interface_has_one_colour_in_the_console_and_the_figures() -> None:
    from core import palette
    from core.kinds import Interface
    from study.analysis import figures
    from widgets import style

    for iface in Interface:
        assert style.INTERFACE_COLORS[iface.value] == palette.INTERFACE_COLORS[iface]
        assert figures.COLORS[iface] == palette.INTERFACE_COLORS[iface]
    assert set(style.INTERFACE_COLORS) == {i.value for i in Interface}


def test_interface_colours_as_a_badge_and_as_text_reach_wcag_aa() -> None:
    """The run page's badge takes the text colour that reads on it, and the outline's block
    headers darken the interface colour until it reads on white: 4.5:1 (WCAG AA) each."""
    from widgets import style

    assert style.contrast("#000000", "#ffffff") == pytest.approx(21.0)
    assert style.contrast("#777777", "#777777") == pytest.approx(1.0)
    for color in (*style.INTERFACE_COLORS.values(), style.NO_INTERFACE_COLOR):
        assert style.contrast(style.text_on(color), color) >= 4.5, color
        shade = style.readable_on_white(color)
        assert style.contrast(shade, "#ffffff") >= 4.5, (color, shade)
    # a colour that already reads on white is kept
    assert style.readable_on_white("#000000") == "#000000"


@pytest.mark.gui
@pytest.mark.parametrize("interface", ["body", "transmitter"])
def test_the_run_page_badge_takes_the_text_colour_that_reads_on_it(qtbot, interface) -> None:
    import re

    from sim.course import load_course
    from widgets import style
    from widgets.runpage import RunPage, RunStepInfo

    page = RunPage()
    qtbot.addWidget(page)
    info = RunStepInfo(
        "run1", "Recorded run 1", "recorded_run", interface, interface, "course1", 1, True
    )
    page.show_step(info, load_course("course1"))
    sheet = page.badge.styleSheet()
    bg = re.search(r"background: (#[0-9a-fA-F]{6})", sheet).group(1)
    fg = re.search(r"; color: (#[0-9a-fA-F]{6})", sheet).group(1)
    assert bg == style.INTERFACE_COLORS[interface]
    assert style.contrast(fg, bg) >= 4.5, (fg, bg)
