"""The measured-data reader fuzzed: valid files written every way the format allows (any column
order, quoting, blanks, line ends, a byte-order mark, blank and comment lines, every float
notation, every kind) read back to exactly the values written, and valid files broken one way
at a time (a column missing, an unknown metric, kind, unit or scene, a bad number, a repeated
row, a short or long row, a bad override or note, bytes that are not UTF-8) refused with a
:class:`ConfigError` naming the file, the line, the column and the value -- never another
exception."""
from __future__ import annotations

import dataclasses
import math
import re
import shutil
import tempfile
from pathlib import Path

import pytest

from warpdem.errors import ConfigError
from warpdem.scenes import SCENES_DIR
from warpdem.validation import COLUMNS, load_measured

hypothesis = pytest.importorskip("hypothesis")
st = hypothesis.strategies

SETTINGS = dict(deadline=None, derandomize=True, database=None,
                suppress_health_check=[hypothesis.HealthCheck.too_slow])

SCENE = "demo_hoe.toml"
OWN_DEPTH_M, OWN_SPEED_M_PER_S = 0.025, 0.5
"""The scene file's own values of the keys the conditions set."""

# the paper's unit -> the metric's SI unit and the factor to it, written out here (not the reader's table)
LENGTH = {"m": 1.0, "cm": 0.01, "mm": 0.001}
AREA = {"m2": 1.0, "cm2": 1e-4, "mm2": 1e-6}
FORCE = {"N": 1.0, "kN": 1000.0}
FRACTION = {"%": 0.01, "frac": 1.0, "-": 1.0, "1": 1.0, "": 1.0}
METRICS = {"soil_cutting_width_m": ("m", LENGTH), "hoe_soil_cutting_width_m": ("m", LENGTH),
           "cross_section_area_m2": ("m2", AREA), "draught_mean_N": ("N", FORCE),
           "vertical_force_mean_N": ("N", FORCE), "disturbance_rate_rho_frac": ("1", FRACTION),
           "repose_angle_deg": ("deg", {"deg": 1.0})}
DIMENSIONLESS = {"-": 1.0, "1": 1.0, "": 1.0}

DEPTHS, SPEEDS = (0.01, 0.015, 0.02, 0.025, 0.03), (0.3, 0.4, 0.5, 0.8)
OVERRIDE_KEYS = {"opener.depth_m": DEPTHS, "opener.speed_m_per_s": SPEEDS}

TEXT = st.text(st.characters(blacklist_categories=("Cs", "Cc", "Zl", "Zp"), blacklist_characters="#="),
               max_size=12).map(str.strip)
"""Free text of a cell: any letters, blanks inside, quotes and commas (no line breaks, no ``=``
that a note would read as a field, no ``#`` that would make a first cell a comment)."""

FLOATS = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False) | st.sampled_from(
    [0.0, -0.0, 1e-300, 5e-324, 123456789.0, 0.1, 2.5])


@st.composite
def number_text(draw, x: float, toml: bool = False) -> str:
    """``x`` in one of the notations the format allows, each of which reads back to ``x`` exactly;
    ``toml``: one TOML allows too (an override's value, a level: no ``.5`` or ``3.``)."""
    text = draw(st.sampled_from([repr(x), format(x, ".17e"), format(x, ".17E"), format(x, ".17g"),
                                 format(x, ".20f") if abs(x) >= 1e-3 or x == 0 else repr(x)]))
    if re.fullmatch(r"-?[0-9]+", text):
        text += ".0"  # .17g of a whole number; TOML would read an integer
    if re.match(r"-?0\.", text) and not toml and draw(st.booleans()):
        text = text.replace("0.", ".", 1)  # .5
    if re.fullmatch(r"-?[0-9]+\.0", text) and not toml and draw(st.booleans()):
        text = text[:-1]  # 3.
    if not text.startswith("-") and draw(st.booleans()):
        text = "+" + text
    assert float(text) == x or (x == 0 and float(text) == 0), (text, x)
    return text


@dataclasses.dataclass
class Row:
    """A row as written (the text of each cell) and what the reader must make of it."""

    cells: dict[str, str]
    expected: dict


@st.composite
def condition(draw) -> tuple[dict[str, float], str]:
    """(key -> value, the overrides cell as written) of a condition."""
    keys = draw(st.lists(st.sampled_from(sorted(OVERRIDE_KEYS)), unique=True, max_size=2))
    values = {k: draw(st.sampled_from(OVERRIDE_KEYS[k])) for k in keys}
    blank = st.sampled_from(["", " "])
    parts = [f"{k}{draw(blank)}={draw(blank)}{draw(number_text(v, toml=True))}" for k, v in values.items()]
    sep = draw(st.sampled_from([";", "; ", " ; "]))
    text = sep.join(parts) + draw(st.sampled_from(["", ";", "; "]))
    return values, text


def _spelled(text: str) -> tuple[str, ...]:
    """The overrides of a cell as the format defines them: ``;``-separated ``key=value``, each side stripped."""
    return tuple(f"{p.split('=', 1)[0].strip()}={p.split('=', 1)[1].strip()}" for p in text.split(";") if p.strip())


@st.composite
def row(draw, index: int, scene_cell: str, scene_path: Path) -> Row:
    kind = draw(st.sampled_from(["value", "value", "ratio", "trend", "sign_change_at"]))
    metric = draw(st.sampled_from(sorted(METRICS)))
    values, overrides = draw(condition())
    si, units = METRICS[metric]
    expected: dict = {"relative_to": None, "swept": None, "swept_values": ()}
    note_fields: list[str] = []
    if kind == "value":
        unit = draw(st.sampled_from(sorted(units)))
        factor = units[unit]
    elif kind == "ratio":
        unit = draw(st.sampled_from(sorted(DIMENSIONLESS)))
        factor, si = 1.0, "1"
        ref_values, ref = draw(condition().filter(lambda c: {**c[0]} != values))
        if ";" in ref.strip().rstrip(";").strip() and (" " in ref or draw(st.booleans())):
            note_fields.append(f'relative_to="{ref}"')  # several overrides with blanks: quoted
        else:
            note_fields.append(f"relative_to={ref.replace(' ', '')}")
        expected["relative_to"] = _spelled(ref)
    else:
        key = "opener.depth_m"
        levels = draw(st.lists(st.sampled_from(DEPTHS), min_size=2, max_size=4, unique=True))
        note_fields += [f"swept={key}", "values=[" + draw(st.sampled_from([",", ", "])).join(
            draw(number_text(v, toml=True)) for v in levels) + "]"]
        draw(st.randoms()).shuffle(note_fields)
        expected.update(swept=key, swept_values=tuple(levels))
        if kind == "trend":
            unit, factor, si = draw(st.sampled_from(sorted(DIMENSIONLESS))), 1.0, "1"
        else:
            unit, si = draw(st.sampled_from(sorted(LENGTH))), "m"
            factor = LENGTH[unit]
    if kind == "trend":
        sign = draw(st.sampled_from([1.0, -1.0]))
        value_text = draw(st.sampled_from(["1", "+1", "1.0", "1e0", "1.", "+.1e1", "10E-1"]))
        if sign < 0:
            value_text = "-" + value_text.lstrip("+")
        value = sign
    else:
        value = draw(FLOATS)
        value_text = draw(number_text(value))
        value *= factor
    uncertainty = draw(st.none() | st.floats(min_value=0, max_value=1e6) | st.just(0.0))
    replicates = draw(st.lists(FLOATS, max_size=4))
    paper = draw(st.none() | FLOATS)
    free = [draw(TEXT) for _ in range(2)]
    note = " ".join(t for t in (free[0], *note_fields, free[1]) if t)
    cells = {
        "source": f"{draw(TEXT)} r{index}".strip(),  # each row its own measurement
        "table": draw(TEXT), "experiment": draw(TEXT), "scene": scene_cell, "overrides": overrides,
        "metric": metric, "kind": kind, "value": value_text, "unit": unit,
        "uncertainty": "" if uncertainty is None else draw(number_text(uncertainty)),
        "replicates": draw(st.sampled_from([";", "; ", " ;"])).join(draw(number_text(r)) for r in replicates)
        + draw(st.sampled_from(["", ";"]) if replicates else st.just("")),
        "paper_dem_value": "" if paper is None else draw(number_text(paper)),
        "note": note,
    }
    expected.update(
        source=cells["source"], table=cells["table"], experiment=cells["experiment"], scene=scene_cell,
        overrides=_spelled(overrides), metric=metric, kind=kind, value=value, unit=unit, si_unit=si,
        uncertainty=None if uncertainty is None else uncertainty * factor,
        replicates=tuple(r * factor for r in replicates), paper_dem_value=None if paper is None else paper * factor,
        note=note, scene_path=scene_path)
    return Row(cells, expected)


@dataclasses.dataclass
class Doc:
    """A CSV file as written: its lines (a header, rows, comments and blank lines), how each
    cell is quoted and padded, the line ends and a byte-order mark."""

    header: list[str]
    lines: list[tuple[str, object]]  # ("header", None), ("row", Row), ("other", text)
    ends: list[str]
    quote: dict[tuple[int, str], bool]
    pad: dict[tuple[int, str], tuple[str, str, bool]]
    bom: bool
    verbatim: set[tuple[int, str]] = dataclasses.field(default_factory=set)

    def cell(self, i: int, name: str, content: str) -> str:
        if (i, name) in self.verbatim:
            return content
        before, after, inside = self.pad.get((i, name), ("", "", False))
        must = any(c in content for c in ',"') or content[:1].isspace() or content.lstrip()[:1] == "#"
        if must or self.quote.get((i, name), False):
            quoted = '"' + content.replace('"', '""') + '"'
            # blanks before a quote: spaces only (a tab there would make the quote part of the cell)
            return (before.replace("\t", " ") + (quoted if not inside else '"' + before + content.replace('"', '""')
                                                 + after + '"') + after)
        return before + content + after

    def render(self) -> tuple[bytes, list[int]]:
        """The file's bytes and the line number of each row."""
        out, numbers = [], []
        for i, (what, item) in enumerate(self.lines):
            if what == "header":
                text = ",".join(self.cell(i, n, n) for n in self.header)
            elif what == "row":
                assert isinstance(item, Row)
                text = ",".join(self.cell(i, n, item.cells[n]) for n in self.header)
                numbers.append(i + 1)
            else:
                text = str(item)
            out.append(text + self.ends[i])
        return ("\ufeff" if self.bom else "").encode() + "".join(out).encode(), numbers

    def rows(self) -> list[Row]:
        return [item for what, item in self.lines if what == "row"]  # type: ignore[misc]


OTHER_LINES = st.sampled_from(["", "   ", ",,,,", " , ,", "# a comment", '#, "a quote that opens no cell',
                               '  # indented, with "quotes", and commas', "#source,table,experiment", '"# quoted"'])


@st.composite
def document(draw, scene_cell: str, scene_path: Path, min_rows: int = 1) -> Doc:
    header = draw(st.permutations(list(COLUMNS)))
    rows = [draw(row(i, scene_cell, scene_path)) for i in range(draw(st.integers(min_rows, 4)))]
    lines: list[tuple[str, object]] = [("other", t) for t in draw(st.lists(OTHER_LINES, max_size=2))]
    lines.append(("header", None))
    for r in rows:
        lines += [("other", t) for t in draw(st.lists(OTHER_LINES, max_size=1))]
        lines.append(("row", r))
    ends = [draw(st.sampled_from(["\n", "\r\n", "\r"])) for _ in lines]
    if draw(st.booleans()):  # one line end for the whole file, as most writers do
        ends = [ends[0]] * len(lines)
    if draw(st.booleans()):
        ends[-1] = ""  # no line end after the last line
    for i in range(len(lines) - 1):  # CR, then an empty line ended by LF: that is one CRLF
        if ends[i] == "\r" and lines[i + 1] == ("other", "") and ends[i + 1].startswith("\n"):
            ends[i] = "\r\n"
    quote, pad = {}, {}
    for i, (what, _) in enumerate(lines):
        if what == "other":
            continue
        for name in header:
            quote[(i, name)] = draw(st.booleans())
            pad[(i, name)] = (draw(st.sampled_from(["", " ", "  ", "\t"])), draw(st.sampled_from(["", " ", "\t"])),
                              draw(st.booleans()))
    return Doc(header, lines, ends, quote, pad, draw(st.booleans()))


def _check_rows(path: Path, doc: Doc) -> None:
    data = load_measured(path)
    _, numbers = doc.render()
    assert len(data.rows) == len(doc.rows())
    for got, want, line in zip(data.rows, doc.rows(), numbers):
        expected = {**want.expected, "file": path.resolve(), "line": line}
        for key, value in expected.items():
            have = getattr(got, key)
            assert have == value and type(have) is type(value), (key, have, value, line)
            if isinstance(value, float):
                assert math.copysign(1, have) == math.copysign(1, value) or value == 0, (key, have, value)
        assert got.replicates == expected["replicates"]


@hypothesis.settings(max_examples=40, **SETTINGS)
@hypothesis.given(st.data())
def test_a_valid_file_written_any_way_reads_back_the_values_written(data):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d) / "a study"
        folder.mkdir()
        where = data.draw(st.sampled_from(["repo", "beside", "absolute"]))
        if where == "repo":
            cell, path = SCENE, (SCENES_DIR / SCENE).resolve()
        else:
            shutil.copy(SCENES_DIR / SCENE, folder / "my bin.toml")
            path = (folder / "my bin.toml").resolve()
            cell = "my bin.toml" if where == "beside" else str(path)
        doc = data.draw(document(cell, path))
        csv_file = folder / "data.csv"
        csv_file.write_bytes(doc.render()[0])
        _check_rows(csv_file, doc)


def test_the_format_allows_what_the_fuzzer_writes(tmp_path):
    """One hand-written file of the notations above, read back exactly (a reader of the fuzz test's
    expectations)."""
    text = ("\ufeff# a comment, with \"a quote\n"
            ' note , unit ,value, "kind",metric,overrides,scene,experiment,table,source,uncertainty,replicates,'
            "paper_dem_value\r\n"
            "\r\n"
            '  "free text, quoted ""x"" swept=opener.depth_m values=[1e-2,0.02]",-,-1., trend ,draught_mean_N,'
            ' opener.speed_m_per_s = +8E-1 ;,demo_hoe.toml,e,t, s ,0,1.5;-2e3 ;,\r\n'
            '"",cm2,+.5,value,cross_section_area_m2,,demo_hoe.toml,,,s2,,,"1.00000000000000000e+01"\r')
    p = tmp_path / "m.csv"
    p.write_bytes(text.encode())
    a, b = load_measured(p).rows
    assert (a.line, a.kind, a.value, a.swept, a.swept_values, a.overrides) == (
        4, "trend", -1.0, "opener.depth_m", (0.01, 0.02), ("opener.speed_m_per_s=+8E-1",))
    assert (a.source, a.uncertainty, a.replicates, a.note[:17]) == ("s", 0.0, (1.5, -2000.0), 'free text, quoted')
    assert (b.line, b.value, b.si_unit, b.paper_dem_value, b.note, b.table) == (5, 0.5e-4, "m2", 10e-4, "", "")


# --------------------------------------------------------------------------------------------
# broken files
# --------------------------------------------------------------------------------------------

BAD_NUMBERS = ["nan", "NaN", "inf", "-inf", "Infinity", "1,5", "1_000", "0x10", "\u0661", "\uff11", "1e", "--1",
               "1.2.3", "e5", ".", "+", "1e400", "-1e309", "5 cm", "1/2", "½", "1 000", "True"]


def _bad_number():
    return st.sampled_from(BAD_NUMBERS) | TEXT.filter(
        lambda t: t and not re.fullmatch(r"[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?", t))


@st.composite
def broken(draw, doc: Doc):
    """``doc`` broken one way: (the bytes, the line the message names or None, the column it
    names or None, texts the message must hold)."""
    how = draw(st.sampled_from(["missing column", "unknown column", "column twice", "metric", "kind", "unit",
                                "number", "negative uncertainty", "trend value", "scene", "override", "cells",
                                "repeated row", "contradicting row", "note", "levels", "not utf-8", "nul",
                                "unclosed quote", "empty"]))
    rows = doc.rows()
    target = rows[draw(st.integers(0, len(rows) - 1))]
    at = next(i for i, (_, item) in enumerate(doc.lines) if item is target)  # its index in the lines
    line = at + 1
    col: str | None = None
    must: list[str] = []

    def set_cell(name: str, text: str, verbatim: bool = False) -> None:
        nonlocal col
        col = name
        target.cells[name] = text
        if verbatim:
            doc.verbatim.add((at, name))

    if how in ("missing column", "unknown column", "column twice"):
        line = next(i for i, (w, _) in enumerate(doc.lines) if w == "header") + 1
        if how == "missing column":
            name = draw(st.sampled_from(list(COLUMNS)))
            doc.header.remove(name)
            must = ["missing column", name]
        elif how == "unknown column":
            name = draw(st.sampled_from(["remarks", "Source", "value_si", "uncertainity", " "]))
            doc.header.insert(draw(st.integers(0, len(doc.header))), name)
            for r in rows:
                r.cells[name] = "x"
            must = ["unknown column", repr(name.strip())]
        else:
            name = draw(st.sampled_from(list(COLUMNS)))
            doc.header.append(name)
            must = ["given twice", repr(name)]
    elif how == "metric":
        bad = draw(st.sampled_from(["furrow_volume_m3", "Draught_mean_N", "draught_mean", "front_draught_mean_N",
                                    "soil_cutting_width_m_clipped", "x"]) | TEXT.filter(bool))
        set_cell("metric", bad)
        must = ["unknown metric", repr(bad)]
    elif how == "kind":
        bad = draw(st.sampled_from(["Value", "values", "slope", "ratios", "sign-change"]) | TEXT.filter(bool))
        hypothesis.assume(bad not in ("value", "ratio", "trend", "sign_change_at"))
        set_cell("kind", bad)
        must = ["unknown kind", repr(bad)]
    elif how == "unit":
        bad = draw(st.sampled_from(["furlong", "CM", "kg", "lbf", "%%", "m/s"]))
        set_cell("unit", bad)
        must = [repr(bad)]
    elif how == "number":
        name = draw(st.sampled_from(["value", "uncertainty", "paper_dem_value", "replicates"]))
        bad = draw(_bad_number())
        hypothesis.assume(not (name == "replicates" and ";" in bad))
        set_cell(name, f"1.0;{bad};2" if name == "replicates" else bad)
        must = [repr(bad)]
    elif how == "negative uncertainty":
        set_cell("uncertainty", "-" + draw(number_text(draw(st.floats(min_value=1e-9, max_value=1e6)))).lstrip("+"))
        must = [">= 0"]
    elif how == "trend value":
        hypothesis.assume(target.expected["kind"] == "trend")
        bad = draw(st.sampled_from(["0", "2", "0.5", "-1.5", "1e-3", "+0"]))
        set_cell("value", bad)
        must = ["+1 or -1", repr(bad)]
    elif how == "scene":
        bad = draw(st.sampled_from(["no_such_scene.toml", "demo_hoe", "scenes/demo_hoe.toml", "~nobody_here/x.toml",
                                    "a" * 300 + ".toml", ".", "..", "/"]))
        set_cell("scene", bad)
        must = ["not found", repr(bad)[:60]]
    elif how == "override":
        bad = draw(st.sampled_from(["opener.depth_m", "=0.02", "opener.depth_m 0.02", "opener..depth_m=1",
                                    "opener.depth_m=[", "opener.no_such_key_m=1", "opener.depth_m=-0.01",
                                    "opener.depth_m=nan", "opener.depth_m=inf", "opener.depth_m=1e400",
                                    'opener.depth_m="deep"', "opener.depth_m=0.02=3",
                                    "opener.depth_m=0.01;opener.depth_m=0.02"]))
        set_cell("overrides", bad)
        key = bad.split("=")[0].strip()
        must = [key.rsplit(".", 1)[-1] or "empty key"]
    elif how == "cells":
        extra = draw(st.sampled_from([-2, -1, 1, 3]))
        last = doc.header[-1]
        if extra < 0:
            doc.lines[at] = ("other", ",".join(doc.cell(at, n, target.cells[n]) for n in doc.header[:extra]))
        else:
            hypothesis.assume(not any(c in target.cells[last] for c in ',"'))
            set_cell(last, target.cells[last] + "," * extra, verbatim=True)
            col = None
        must = [f"{len(doc.header) + extra} cells, the header has {len(doc.header)} columns"]
    elif how in ("repeated row", "contradicting row"):
        copy = Row(dict(target.cells), target.expected)
        if how == "contradicting row":
            hypothesis.assume(target.expected["kind"] != "trend")
            copy.cells["value"] = "1.5" if float(target.cells["value"]) != 1.5 else "2.5"
        doc.lines.append(("row", copy))
        doc.ends = [*doc.ends[:-1], doc.ends[-1] or "\n", "\n"]
        line = len(doc.lines)
        must = ["again" if how == "repeated row" else "the same measurement", f"{line}: ", f":{at + 1} "]
    elif how == "note":
        kind = target.expected["kind"]
        hypothesis.assume(kind != "value")
        field = "relative_to" if kind == "ratio" else "swept"
        bad = draw(st.sampled_from(["drop", "twice", "quote"]))
        note = target.cells["note"]
        if bad != "twice":
            note = re.sub(field + r'=("[^"]*"|\S*)', "", note)
        if bad == "twice":
            note += " relative_to=opener.depth_m=0.02" if kind == "ratio" else " swept=opener.speed_m_per_s"
        elif bad == "quote":
            note += f' {field}="opener.depth_m'
        set_cell("note", note)
        must = [field + "=", {"drop": "needs", "twice": "given 2 times", "quote": "not closed"}[bad]]
    elif how == "levels":
        hypothesis.assume(target.expected["kind"] in ("trend", "sign_change_at"))
        bad = draw(st.sampled_from(["[0.02, 0.02]", "[0.02]", "[]", "[0.02, -1]", "[0.02, nan]", "[0.02, inf]",
                                    "[0.02, true]", '[0.02, "x"]', "[[0.02], [0.03]]", "[0.02,", "0.02",
                                    "[0.02, 1e400]"]))
        set_cell("note", re.sub(r"values=\[[^\]]*\]", "values=" + bad.replace("\\", ""), target.cells["note"]))
        must = ["swept=" if bad.startswith("[0.02") and bad != "[0.02," else "values="]
    elif how in ("not utf-8", "nul"):
        raw, _ = doc.render()
        start = len(_line_prefix(raw, line))
        if how == "nul":
            return raw[:start] + b"\0" + raw[start:], line, None, ["NUL"]
        byte = draw(st.sampled_from([b"\xe9", b"\xff", b"\x80", b"\xc3(", b"\xed\xa0\x80"]))
        comma = raw.index(b",", start)
        return raw[:comma] + byte + raw[comma:], line, None, ["not UTF-8", f"byte {comma} "]
    elif how == "unclosed quote":
        name = draw(st.sampled_from(list(COLUMNS)))
        hypothesis.assume(not any(c in target.cells[name] for c in ',"'))
        set_cell(name, '"' + target.cells[name], verbatim=True)
        # not closed on its line, or closed by the opening quote of a later cell with text after it
        col, must = None, ["the quote that opens the cell is not closed|after the quote that closes the cell"]
    else:  # empty
        text = draw(st.sampled_from(["", "\ufeff", "\n\n", "  \r\n", "# only a comment\n", ",,,\n"]))
        return text.encode(), None, None, ["no header line"]
    return doc.render()[0], line, col, must


def _line_prefix(raw: bytes, line: int) -> bytes:
    """The bytes before physical line ``line`` (1-based) of ``raw``."""
    text = raw.decode("utf-8")
    lines = re.split(r"(\r\n|\n|\r)", text)
    return "".join(lines[: 2 * (line - 1)]).encode()


@hypothesis.settings(max_examples=60, **SETTINGS)
@hypothesis.given(st.data())
def test_a_broken_file_is_refused_naming_file_line_column_and_value(data):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        doc = data.draw(document(SCENE, (SCENES_DIR / SCENE).resolve()))
        raw, line, col, must = data.draw(broken(doc))
        p = folder / "bad.csv"
        p.write_bytes(raw)
        with pytest.raises(ConfigError) as info:  # any other exception fails the test
            load_measured(p)
        msg = str(info.value)
        where = f"{p.resolve()}:{line}: " if line is not None else f"{p.resolve()}"
        assert msg.startswith(where), (msg, where)
        if col is not None:
            assert f"column {doc.header.index(col) + 1} {col!r}: " in msg, (msg, col)
        for text in must:
            assert any(t in msg for t in text.split("|")), (msg, text)
        assert "\n" not in msg and "Traceback" not in msg


# --------------------------------------------------------------------------------------------
# what the fuzzing found, each once by hand
# --------------------------------------------------------------------------------------------

HEAD = ",".join(COLUMNS)
ROW = "demo,T1,furrow,demo_hoe.toml,,soil_cutting_width_m,value,2.5,cm,,,,"
TREND = "demo,T1,furrow,demo_hoe.toml,,draught_mean_N,trend,1,-,,,,"
RATIO = "demo,T1,furrow,demo_hoe.toml,,draught_mean_N,ratio,2,-,,,,"

REFUSED = [
    # (the file's bytes, where the message points, what it says)
    ((HEAD + "\n" + ROW + '"note\n').encode(), ":2: column 13 'note'", "not closed"),  # else: read, the quote dropped
    ((HEAD + "\n" + ROW + '"note').encode(), ":2: column 13 'note'", "not closed"),  # the same at the end of the file
    ((HEAD + "\n" + RATIO + '"relative_to=""opener.depth_m=0.015"\n').encode(), ":2: column 13 'note'",
     "not closed"),  # else: relative_to=opener.depth_m=0.01: the last digit cut off
    ((HEAD + "\n" + RATIO + "relative_to=opener.depth_m=0.01 relative_to=opener.depth_m=0.03\n").encode(),
     ":2: column 13 'note'", "relative_to= given 2 times"),  # else: the first, silently
    ((HEAD + "\n" + TREND + '"swept=opener.depth_m values=[0.01, 0.01]"\n').encode(), ":2: column 13 'note'",
     "0.01 given twice"),  # else: a trend between two equal levels
    ((HEAD + "\n" + ROW.replace(",2.5,", ",1_000,") + "\n").encode(), ":2: column 8 'value'", "'1_000': not a number"),
    # else: 2
    ((HEAD + "\n" + ROW.replace(",2.5,", ",\u0662,") + "\n").encode(), ":2: column 8 'value'", "not a number"),
    ((HEAD + "\n" + ROW.replace(",2.5,", ",\uff12,") + "\n").encode(), ":2: column 8 'value'", "not a number"),
    ((HEAD + "\n" + ROW.replace("soil_cutting_width_m,value,2.5,cm", "draught_mean_N,value,1e308,kN") + "\n").encode(),
     ":2: column 8 'value'", "beyond the floating-point range"),  # else: inf
    ((HEAD + "\n" + ROW.replace("soil_cutting_width_m,value,2.5,cm,,", "draught_mean_N,value,1,kN,,1;1e306")
      + "\n").encode(), ":2: column 11 'replicates'", "replicate = '1e306': beyond"),  # else: inf
    ((HEAD + "\n" + ROW.replace("demo_hoe.toml", "~no_such_user_here/x.toml") + "\n").encode(),
     ":2: column 4 'scene'", "not found"),  # else: RuntimeError: Could not determine home directory
    ((HEAD + "\n" + ROW.replace("demo_hoe.toml", "a" * 300 + ".toml") + "\n").encode(), ":2: column 4 'scene'",
     "not found"),  # else: OSError: File name too long
    ((HEAD + "\n" + ROW.replace("T1,furrow", '"T1,furrow') + '"a note"\n').encode(), ":2: column 2 'table'",
     "text 'a note\"' after the quote that closes the cell"),  # a stray quote: was cells run together
    ((HEAD + "\n" + ROW.replace("furrow", '"furrow" pass') + "\n").encode(), ":2: column 3 'experiment'",
     "text ' pass' after the quote that closes the cell \"furrow\""),
    ((HEAD + "\n" + ROW + "\n" + ROW + "\n").encode(), ":3: ", "the row of"),  # else: read twice
    ((HEAD + "\n" + ROW + "\n" + ROW.replace(",2.5,", ",2.7,") + "\n").encode(), ":3: ",
     "the same measurement as"),  # else: read: two values of one measurement
    ((HEAD + "\n" + ROW.replace("cm", "furlong ") + "\n").encode(), ":2: column 9 'unit'", "unit 'furlong': unknown"),
    ((HEAD + "\n" + ROW + "\n").encode().replace(b"furrow", b"caf\xe9"), ":2: ",
     f"byte {len(HEAD) + 1 + ROW.index('furrow') + 3} (0xe9)"),  # else: the byte, no line
    ("\ufeff".encode() + (HEAD + "\n" + ROW + "\n").encode().replace(b"furrow", b"caf\xe9"), ":2: ",
     f"byte {3 + len(HEAD) + 1 + ROW.index('furrow') + 3} (0xe9)"),  # the mark counted: was 3 bytes short
    ((HEAD + "\n" + ROW + "\n").encode("utf-16"), "", "UTF-16 text; save it as UTF-8"),  # else: byte 0 is not UTF-8
    ((HEAD + "\n" + ROW + "\n").encode("utf-16-le"), ":1: ", "a NUL character"),  # else: unknown column 's\x00o\x00...'
]


@pytest.mark.parametrize("raw, where, says", REFUSED, ids=[str(i) for i in range(len(REFUSED))])
def test_what_the_fuzzing_found_is_refused_naming_where(tmp_path, raw, where, says):
    p = tmp_path / "m.csv"
    p.write_bytes(raw)
    with pytest.raises(ConfigError) as info:
        load_measured(p)
    assert str(info.value).startswith(f"{p.resolve()}{where}"), str(info.value)
    assert says in str(info.value), str(info.value)


def test_a_long_cell_reads(tmp_path):
    """A note of 200 000 characters: the csv module's field size limit raised _csv.Error."""
    p = tmp_path / "m.csv"
    p.write_text(HEAD + "\n" + ROW + "x" * 200_000 + "\n")
    assert load_measured(p).rows[0].note == "x" * 200_000


def test_a_quote_in_a_comment_opens_no_cell(tmp_path):
    """A comment whose first cell is ``#`` and whose second opens a quote swallowed every row
    after it: the file read no rows at all."""
    p = tmp_path / "m.csv"
    p.write_text(HEAD + '\n#,"a quote, never closed\n' + ROW + "\n" + ROW.replace("T1", "T2") + "\n")
    assert [r.line for r in load_measured(p).rows] == [3, 4]


@pytest.mark.parametrize("char", ["\x0c", "\x0b", "\x1c", "\x85", "\u2028", "\u2029"])
def test_a_character_python_splits_lines_at_is_text_of_its_cell(tmp_path, char):
    """str.splitlines breaks lines at these; a cell holding one was split into two rows."""
    p = tmp_path / "m.csv"
    p.write_text(HEAD + "\n" + ROW.replace("furrow", f"fur{char}row") + "\n" + ROW.replace("T1", "T2") + "\n")
    a, b = load_measured(p).rows
    assert (a.experiment, a.line, b.line) == (f"fur{char}row", 2, 3)


def test_a_blank_before_a_quote_still_quotes_the_cell(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text(HEAD + "\n" + ROW.replace("T1,furrow", 'T1, "furrow, the first pass"') + "\n")
    assert load_measured(p).rows[0].experiment == "furrow, the first pass"


def test_a_scene_file_that_is_no_scene_is_blamed_on_the_scene_column(tmp_path):
    (tmp_path / "notes.toml").write_text("x = 1\n")
    (tmp_path / "binary.toml").write_bytes(b"\xff\xfe\x00")
    for name in ("notes.toml", "binary.toml"):
        p = tmp_path / "m.csv"
        p.write_text(HEAD + "\n" + ROW.replace("demo_hoe.toml", name).replace(",,soil", ",opener.depth_m=0.02,soil")
                     + "\n")
        with pytest.raises(ConfigError, match=rf"m\.csv:2: column 4 'scene': .*{name}"):  # else: column 5 'overrides'
            load_measured(p)


@pytest.mark.parametrize("column, cell, says", [
    ("kind", "Value", "'Value': unknown kind (did you mean 'value'?)"),
    ("metric", "draught_mean_n", "'draught_mean_n': unknown metric (did you mean 'draught_mean_N'?)"),
    ("metric", "hoe_draugth_mean_N", "(did you mean 'hoe_draught_mean_N'?)"),
    ("unit", "CM", "unit 'CM': unknown (did you mean 'cm'?)"),
])
def test_a_misspelt_name_is_answered_with_the_name_meant(tmp_path, column, cell, says):
    p = tmp_path / "m.csv"
    p.write_text(HEAD + "\n" + ",".join(cell if c == column else v for c, v in zip(COLUMNS, ROW.split(","))) + "\n")
    with pytest.raises(ConfigError, match=re.escape(f"m.csv:2: column {COLUMNS.index(column) + 1} '{column}': ")) as e:
        load_measured(p)
    assert says in str(e.value), str(e.value)
    p.write_text(HEAD.replace("source", "Source") + "\n" + ROW + "\n")
    with pytest.raises(ConfigError, match=re.escape("column 1 'Source': unknown column (did you mean 'source'?)")):
        load_measured(p)


def test_a_key_set_twice_in_a_condition_is_refused(tmp_path):
    """The last setting won silently: which depth did the paper mean?"""
    p = tmp_path / "m.csv"
    p.write_text(HEAD + "\n" + ROW.replace(",,soil", ",opener.depth_m=0.01; opener.depth_m = 0.02,soil") + "\n")
    with pytest.raises(ConfigError, match=re.escape("m.csv:2: column 5 'overrides': opener.depth_m: set twice "
                                                    "(opener.depth_m=0.01; opener.depth_m = 0.02)")):
        load_measured(p)
    p.write_text(HEAD + "\n" + RATIO + '"relative_to=opener.speed_m_per_s=0.3;opener.speed_m_per_s=0.4"\n')
    with pytest.raises(ConfigError, match=re.escape("m.csv:2: column 13 'note': relative_to=opener.speed_m_per_s=0.3;"
                                                    "opener.speed_m_per_s=0.4: opener.speed_m_per_s: set twice")):
        load_measured(p)
