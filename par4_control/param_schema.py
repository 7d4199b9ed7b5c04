"""The parameter schema (config/parameter_schema.yaml): what every parameter is, in one place.

Pure (no ROS): the nodes turn a `Spec` into a ParameterDescriptor and an on-set check
(par4_control.nodes.parameters.declare_from_config), tools/update_readme.py into the README's table, and
test/test_param_schema.py holds config/par4.yaml to it.

    schema = load()                                  # the installed / source-tree schema
    specs = schema.for_node("plant")                 # `/**` overlaid by the node's section
    specs["watchdog_periods"].check(0)               # -> "watchdog_periods = 0 refused: ..." or None
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from par4_msgs_py import wiring

from .config import WILDCARD, ConfigError, find_params_file, flatten, load_node_params, read_yaml

SCHEMA_NAME = "parameter_schema.yaml"
SCALAR_TYPES = ("bool", "integer", "double", "string")
ARRAY_TYPES = ("double_array", "integer_array")
REQUIRED = ("type", "unit", "description", "read_only")
OPTIONAL = ("range", "length", "length_multiple_of", "choices", "choices_from")
_WORD = {"bool": "a bool", "integer": "an integer", "double": "a double", "string": "a string"}


class SchemaError(ConfigError):
    """The schema file itself is malformed; the message names the entry."""


def find_schema_file() -> Path:
    """Next to config/par4.yaml, in the source tree or the colcon install."""
    return find_params_file().parent / SCHEMA_NAME


def fmt(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


@dataclass(frozen=True)
class Interval:
    """A range with stated ends: `[` `]` inclusive, `(` `)` exclusive; lo/hi may be +-inf."""

    lo: float
    hi: float
    lo_closed: bool
    hi_closed: bool
    lo_text: str = ""
    hi_text: str = ""

    _PATTERN = re.compile(r"^\s*([\[(])\s*([^,\s]+)\s*,\s*([^,\s]+)\s*([\])])\s*$")

    @staticmethod
    def parse(text: str, names: dict[str, float] | None = None) -> Interval:
        """Parse "[1, 20]", "(0, inf)", "[-pi, pi]" or "(0, drive_peak_torque]" (a derived name)."""
        m = Interval._PATTERN.match(str(text))
        if not m:
            raise SchemaError(f"range {text!r} is not an interval such as [1, 20] or (0, inf)")
        lo, lo_text = _bound(m.group(2), names or {})
        hi, hi_text = _bound(m.group(3), names or {})
        if not lo <= hi:
            raise SchemaError(f"range {text!r}: the lower end is above the upper end")
        return Interval(lo, hi, m.group(1) == "[", m.group(4) == "]", lo_text, hi_text)

    def __contains__(self, x: float) -> bool:
        above = x >= self.lo if self.lo_closed else x > self.lo
        below = x <= self.hi if self.hi_closed else x < self.hi
        return above and below

    def __str__(self) -> str:
        return f"{'[' if self.lo_closed else '('}{self.lo_text}, {self.hi_text}{']' if self.hi_closed else ')'}"

    def integer_ends(self) -> tuple[float, float]:
        """The smallest and largest integers inside (+-inf where unbounded)."""
        lo = self.lo if math.isinf(self.lo) else math.ceil(self.lo) if self.lo_closed else math.floor(self.lo) + 1
        hi = self.hi if math.isinf(self.hi) else math.floor(self.hi) if self.hi_closed else math.ceil(self.hi) - 1
        return lo, hi


def _bound(token: str, names: dict[str, float]) -> tuple[float, str]:
    sign, word = (-1.0, token[1:]) if token.startswith("-") else (1.0, token.lstrip("+"))
    if word in ("inf", "pi"):
        return sign * (math.inf if word == "inf" else math.pi), token
    if word in names:
        return sign * names[word], fmt(sign * names[word])
    try:
        value = float(word)
    except ValueError:
        raise SchemaError(f"range bound {token!r} is neither a number, inf, pi nor a derived name") from None
    return sign * value, token


@dataclass(frozen=True)
class Derived:
    """A bound computed from par4.yaml values (the product of `factors`), so no number is copied."""

    name: str
    value: float
    unit: str
    description: str
    factors: tuple[tuple[str, float, str], ...]  # (parameter, value, unit)

    def explain(self) -> str:
        terms = " x ".join(f"{name} {fmt(v)} {unit}" for name, v, unit in self.factors)
        return f"{self.description} ({terms} = {fmt(self.value)} {self.unit})"


@dataclass(frozen=True)
class Spec:
    name: str
    type: str
    unit: str
    description: str
    read_only: bool
    range: Interval | None = None  # scalars: the value; arrays: every element
    length: Interval | None = None  # arrays only
    length_multiple_of: int = 1
    choices: tuple[str, ...] = ()

    @property
    def is_array(self) -> bool:
        return self.type in ARRAY_TYPES

    @property
    def element_type(self) -> str:
        return self.type.removesuffix("_array")

    def allowed(self) -> str:
        """What is accepted, in words: "an integer in [1, 20] periods",
        "4 values, each a finite double in (0, 95] N·m", "one of pd, spd, spd_tde"."""
        if self.choices:
            return "one of " + ", ".join(self.choices)
        kind = self.element_type
        word = "a finite double" if kind == "double" else _WORD[kind]
        unit = "" if self.unit == "-" else self.unit
        each = f"{word} in {self.range}{' ' + unit if unit else ''}" if self.range else \
            f"{word} ({unit})" if unit else word
        if not self.is_array:
            return each
        lo, hi = self.length.integer_ends() if self.length else (0, math.inf)
        count = f"{lo}" if lo == hi else f"{lo} or more" if math.isinf(hi) else f"{lo} to {hi}"
        if self.length_multiple_of > 1:
            count += f" (a multiple of {self.length_multiple_of})"
        return f"{count} values, each {each}"

    def allowed_short(self) -> str:
        """The README's "allowed" cell: "[1, 20]", "4 × (0, 95]", "circle, point_to_point"."""
        if self.choices:
            return ", ".join(self.choices)
        each = str(self.range) if self.range else {"double": "finite", "bool": "true, false"}.get(self.element_type,
                                                                                                 "any")
        if not self.is_array:
            return each
        lo, hi = self.length.integer_ends() if self.length else (0, math.inf)
        count = f"{lo}" if lo == hi else f"{lo}+" if math.isinf(hi) else f"{lo}-{hi}"
        if self.length_multiple_of > 1:
            count += f" (rows of {self.length_multiple_of})"
        return f"{count} × {each}"

    def check(self, value: Any) -> str | None:
        """None if `value` meets the spec, else the refusal: parameter, value, what is allowed."""
        problem = self._problem(value)
        if problem is None:
            return None
        return f"{self.name} = {_show(value)} refused: {problem}; allowed: {self.allowed()}"

    def _problem(self, value: Any) -> str | None:
        if not self.is_array:
            return self._scalar_problem(value, self.type, self.range)
        if not _is_array(value):
            return f"not an array ({type(value).__name__})"
        values = list(value)
        if self.length is not None and len(values) not in self.length:
            return f"has {len(values)} values"
        if len(values) % self.length_multiple_of:
            return f"has {len(values)} values, not a multiple of {self.length_multiple_of}"
        for i, v in enumerate(values):
            problem = self._scalar_problem(v, self.element_type, self.range)
            if problem is not None:
                return f"element {i} ({_show(v)}) is {problem.removeprefix('is ')}"
        return None

    def _scalar_problem(self, v: Any, kind: str, rng: Interval | None) -> str | None:
        ok_type = {"bool": lambda: isinstance(v, bool),
                   "integer": lambda: isinstance(v, int) and not isinstance(v, bool),
                   "double": lambda: isinstance(v, float),
                   "string": lambda: isinstance(v, str)}[kind]()
        if not ok_type:
            return f"is of the wrong type ({type(v).__name__}, expected {kind})"
        if kind == "double" and not math.isfinite(v):
            return "is not finite"
        if kind in ("integer", "double") and rng is not None and v not in rng:
            return "is out of range"
        if self.choices and v not in self.choices:
            return "is not a choice"
        return None

    def constraints(self) -> str:
        """ParameterDescriptor.additional_constraints: the whole spec, also what FloatingPointRange /
        IntegerRange cannot say (open ends, array lengths and elements, choices, finiteness)."""
        return f"{self.allowed()}; {'read-only (taken at start)' if self.read_only else 'live (honoured at once)'}"

    def summary(self) -> str:
        """ParameterDescriptor.description: the one line and the unit."""
        return self.description if self.unit == "-" else f"{self.description} [{self.unit}]"


def _is_array(value: Any) -> bool:
    """Lists, tuples, array.array and numpy arrays (what rclpy may hand over), not strings."""
    return not isinstance(value, str | bytes | dict) and hasattr(value, "__len__") and hasattr(value, "__iter__")


def _show(value: Any, limit: int = 8) -> str:
    """A value as an operator writes it (YAML-like), long arrays shortened to `limit` items."""
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if _is_array(value):
        items = list(value)
        text = ", ".join(_show(v) for v in items[:limit])
        return f"[{text}{', ...' if len(items) > limit else ''}]"
    return repr(float(value)) if isinstance(value, float) else repr(value)


@dataclass(frozen=True)
class Schema:
    sections: dict[str, dict[str, Spec]]
    derived: dict[str, Derived]

    def for_node(self, node_name: str) -> dict[str, Spec]:
        """A node's specs: the shared `/**` section overlaid by its own, as the parameters merge."""
        out = dict(self.sections.get(WILDCARD, {}))
        out.update(self.sections.get(node_name, {}))
        return out


def load(path: str | Path | None = None, params_file: str | Path | None = None) -> Schema:
    """Read and check the schema; derived bounds are computed from `params_file` (par4.yaml)."""
    path = Path(path) if path else find_schema_file()
    try:
        doc = read_yaml(path) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise SchemaError(f"{path}: {exc}") from exc
    raw_derived = doc.pop("derived", {}) or {}
    units = {(sec, name): body.get("unit", "") for sec, entries in doc.items() for name, body in entries.items()}
    derived = {name: _derived(name, body, params_file, units) for name, body in raw_derived.items()}
    values = {name: d.value for name, d in derived.items()}
    sections = {}
    for section, entries in doc.items():
        if not isinstance(entries, dict):
            raise SchemaError(f"{path}: section {section!r} is not a mapping of parameters")
        sections[section] = {name: _spec(f"{section}: {name}", name, body, values, derived)
                             for name, body in entries.items()}
    return Schema(sections, derived)


def _derived(name: str, body: dict, params_file, units) -> Derived:
    factors = []
    for ref in body["product"]:
        section, _, key = str(ref).partition("/")
        params = load_node_params(section, params_file)
        if key not in params:
            raise SchemaError(f"derived {name}: {ref} is not a parameter of config/par4.yaml")
        factors.append((f"{section}'s {key}", float(params[key]), units.get((section, key), "")))
    return Derived(name, math.prod(v for _, v, _ in factors), str(body["unit"]), str(body["description"]),
                   tuple(factors))


def _spec(where: str, name: str, body: Any, values: dict[str, float], derived: dict[str, Derived]) -> Spec:
    if not isinstance(body, dict):
        raise SchemaError(f"{where}: an entry is a mapping of {', '.join(REQUIRED)}")
    missing = [k for k in REQUIRED if k not in body]
    unknown = sorted(set(body) - set(REQUIRED) - set(OPTIONAL))
    if missing or unknown:
        raise SchemaError(f"{where}: missing {missing}, unknown {unknown}")
    kind = body["type"]
    if kind not in SCALAR_TYPES + ARRAY_TYPES:
        raise SchemaError(f"{where}: type {kind!r} is not one of {SCALAR_TYPES + ARRAY_TYPES}")
    if not isinstance(body["read_only"], bool):
        raise SchemaError(f"{where}: read_only must be true or false")
    numeric = kind in ("integer", "double") + ARRAY_TYPES
    if "range" in body and not numeric:
        raise SchemaError(f"{where}: a range needs a numeric type")
    if ("length" in body or "length_multiple_of" in body) and kind not in ARRAY_TYPES:
        raise SchemaError(f"{where}: length is for arrays")
    if ("choices" in body or "choices_from" in body) and kind != "string":
        raise SchemaError(f"{where}: choices are for strings")
    choices = body.get("choices", ())
    if "choices_from" in body:  # a tuple of the wiring's (the controller types it encodes as codes)
        choices = getattr(wiring, str(body["choices_from"]), None)
        if not isinstance(choices, tuple):
            raise SchemaError(f"{where}: choices_from {body['choices_from']!r} is no tuple of par4_msgs_py.wiring")
    length = body.get("length")
    description = str(body["description"])
    for d in derived.values():
        description = description.replace("{" + d.name + "}", d.explain())
    if "\n" in description:
        raise SchemaError(f"{where}: the description is one line")
    try:
        return Spec(
            name=name, type=kind, unit=str(body["unit"]), description=description, read_only=body["read_only"],
            range=Interval.parse(body["range"], values) if "range" in body else None,
            length=Interval(length, length, True, True, str(length), str(length)) if isinstance(length, int)
            else Interval.parse(length) if length is not None else None,
            length_multiple_of=int(body.get("length_multiple_of", 1)),
            choices=tuple(str(c) for c in choices),
        )
    except SchemaError as exc:
        raise SchemaError(f"{where}: {exc}") from exc


def config_problems(schema: Schema | None = None, params_file: str | Path | None = None) -> list[str]:
    """How par4.yaml and the schema disagree: keys without an entry, entries without a key, defaults
    outside their own spec. Empty when they agree."""
    schema = schema or load(params_file=params_file)
    path = Path(params_file) if params_file else find_params_file()
    doc = read_yaml(path) or {}
    problems = []
    for section in sorted(set(doc) | set(schema.sections)):
        own = _own(doc, section)
        specs = schema.sections.get(section, {})
        for name in sorted(set(own) - set(specs)):
            problems.append(f"{section}: {name} is in par4.yaml but has no schema entry")
        for name in sorted(set(specs) - set(own)):
            problems.append(f"{section}: {name} has a schema entry but is not in par4.yaml")
        for name in sorted(set(own) & set(specs)):
            reason = specs[name].check(own[name])
            if reason:
                problems.append(f"{section}: default {reason}")
    return problems


def _own(doc: dict, section: str) -> dict[str, Any]:
    body = doc.get(section) or {}
    return flatten(body.get("ros__parameters", {}) or {})


def markdown_table(schema: Schema | None = None, params_file: str | Path | None = None) -> str:
    """The README's parameter tables, one per section, with par4.yaml's defaults."""
    schema = schema or load(params_file=params_file)
    path = Path(params_file) if params_file else find_params_file()
    doc = read_yaml(path) or {}
    lines = []
    for section, specs in schema.sections.items():
        own = _own(doc, section)
        lines += [f"**`{section}`**" + (" (every node)" if section == WILDCARD else ""), "",
                  "| parameter | type | allowed | unit | default | live | description |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]
        for name, s in specs.items():
            default = own.get(name, "")
            shown = (default or '""') if isinstance(default, str) else _show(default, limit=1000)
            cells = (f"`{name}`", s.type, s.allowed_short(), s.unit, f"`{shown}`",
                     "read-only" if s.read_only else "**live**", s.description)
            lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"
