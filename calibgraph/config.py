"""YAML configs: loading, ``--set dotted.key=value`` overrides, and validation errors that name
the key, the value and what is allowed.

Each pipeline declares its config as a pydantic model (``pipelines/<name>.py``); the ``pipeline``
key of a config file says which one it is.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Any, Literal, Sequence

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from calibgraph.errors import ConfigError
from calibgraph.gravity import normal_gravity

PACKAGED_CONFIGS = Path(__file__).resolve().parent / "configs"


class Strict(BaseModel):
    """Base of config sections: unknown keys are errors, not silently ignored."""

    model_config = ConfigDict(extra="forbid", validate_default=True)


class GravityLocation(Strict):
    latitude_deg: float = Field(ge=-90, le=90)
    height_m: float = Field(0.0, ge=-500, le=10000)


def gravity_value(spec: float | GravityLocation) -> float:
    """Gravity in m/s^2 from a number or a location (WGS-84 normal gravity)."""
    if isinstance(spec, GravityLocation):
        return normal_gravity(spec.latitude_deg, spec.height_m)
    return float(spec)


def check_gravity(value: Any) -> Any:
    if isinstance(value, bool):
        raise ValueError("give a number in m/s^2 or {latitude_deg, height_m}")
    if isinstance(value, (int, float)):
        if not 9.7 <= value <= 9.9:
            hint = " (that looks like cm/s^2)" if 970 <= value <= 990 else " (that looks like g, not m/s^2)" if 0.9 < value < 1.1 else ""
            raise ValueError(f"gravity must be in m/s^2, between 9.7 and 9.9 on Earth's surface{hint}")
    return value


def auto_or_positive(value: Any, unit: str) -> Any:
    """For ``noise_sigma``-like keys: the word auto, or a number > 0 in ``unit``."""
    if value != "auto" and not value > 0:
        raise ValueError(f"must be 'auto' or a number > 0 ({unit})")
    return value


class RobustConfig(Strict):
    kernel: Literal["none", "huber", "cauchy", "tukey", "geman_mcclure"] = "none"
    k: float = Field(1.345, gt=0, description="threshold in units of the residual's sigma")


class FactorEntry(Strict):
    """An extra factor for a stage's graph: a registered name, its variables and its parameters."""

    name: str

    @field_validator("name")
    @classmethod
    def _registered(cls, value: str) -> str:
        from calibgraph.factors.registry import available_factors

        names = available_factors()
        if value not in names:
            raise ValueError(
                f"this factor is not registered; available: {', '.join(names)} "
                "(plugins register through the 'calibgraph.factors' entry-point group)"
            )
        return value

    variables: dict[str, str] = Field(default_factory=dict, description="factor role -> graph variable name")
    params: dict[str, Any] = Field(default_factory=dict)


class SolverConfig(Strict):
    max_iterations: int = Field(100, ge=1)
    relative_tolerance: float = Field(1e-8, gt=0)


def _set_dotted(raw: dict, dotted: str, value: Any, source: str) -> None:
    parts = dotted.split(".")
    node = raw
    for i, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        if not isinstance(child, dict):
            raise ConfigError(f"{source}: --set {dotted}: '{'.'.join(parts[: i + 1])}' is a value, not a section")
        node = child
    node[parts[-1]] = value


def parse_override(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise ConfigError(f"--set {text}: expected dotted.key=value, e.g. --set static.init_duration=50")
    key, value = text.split("=", 1)
    key = key.strip()
    if not key or any(not p for p in key.split(".")):
        raise ConfigError(f"--set {text}: the key is empty")
    try:
        parsed = yaml.safe_load(value) if value.strip() else None
    except yaml.YAMLError:
        parsed = value
    return key, parsed


def resolve_config_path(spec: str | Path) -> Path:
    """A config file path, or the name of a packaged config (``imu_intrinsics``)."""
    path = Path(spec)
    if path.is_file():
        return path
    for candidate in (PACKAGED_CONFIGS / path.name, PACKAGED_CONFIGS / f"{path.name}.yaml"):
        if candidate.is_file():
            return candidate
    names = sorted(p.stem for p in PACKAGED_CONFIGS.glob("*.yaml")) if PACKAGED_CONFIGS.is_dir() else []
    raise ConfigError(f"{spec}: no such config file; packaged configs: {', '.join(names) or 'none'}")


def config_label(path: str | Path) -> str:
    """How messages name a config: a packaged one by its name (``packaged config 'flight'``), not by
    where the virtual environment installed it; a user's file by its path."""
    path = Path(path)
    try:
        packaged = path.resolve().parent == PACKAGED_CONFIGS
    except OSError:
        packaged = False
    return f"packaged config '{path.stem}'" if packaged else str(path)


def load_raw(spec: str | Path, overrides: list[str] = ()) -> tuple[dict, Path]:
    path = resolve_config_path(spec)
    label = config_label(path)
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(f"{label}: not valid YAML{where}: {getattr(exc, 'problem', exc)}") from None
    except OSError as exc:
        raise ConfigError(f"{label}: cannot be read ({exc.strerror})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{label}: the top level must be a mapping of keys, not {type(raw).__name__}")
    for text in overrides:
        key, value = parse_override(text)
        _set_dotted(raw, key, value, label)
    return raw, path


def _allowed_keys(model: type[BaseModel], loc: tuple) -> list[str]:
    """Field names of the section at ``loc`` (for 'unknown key' messages)."""
    current: Any = model
    for part in loc:
        if isinstance(part, int):  # an item of a list section: same model
            continue
        fields = getattr(current, "model_fields", None)
        if fields is None or part not in fields:
            return []
        annotation = fields[part].annotation
        candidates = [annotation, *getattr(annotation, "__args__", ())]
        current = next((c for c in candidates if isinstance(c, type) and issubclass(c, BaseModel)), None)
        if current is None:
            return []
    return list(getattr(current, "model_fields", {}))


def _dotted(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


# pydantic names the member of a union it tried in the error's location ('float', "literal['auto']",
# a model's class name): such a part is not a config key
_UNION_TAG = re.compile(r"^(float|int|str|bool|none|list\[.*\]|dict\[.*\]|literal\[.*\]|[A-Z]\w*)$")


def _accepts(error: dict, model: type[BaseModel], loc: tuple) -> str:
    """What one failed alternative of a key accepts, in words."""
    kind, msg = error["type"], error["msg"]
    if kind in ("float_parsing", "float_type", "int_parsing", "int_type"):
        return "a number"
    if kind in ("bool_parsing", "bool_type"):
        return "true or false"
    if kind in ("list_type",):
        return "a list"
    if kind == "literal_error":
        return msg.removeprefix("Input should be ").replace("'", "")
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        tag = next((p for p in error["loc"] if isinstance(p, str) and p[:1].isupper()), None)
        section = getattr(sys.modules.get(model.__module__), tag, None) if tag else None
        fields = list(getattr(section, "model_fields", {})) if section is not None else []
        return "a section with " + ", ".join(fields) if fields else "a section"
    return msg.removeprefix("Value error, ")


def format_validation_error(exc: ValidationError, model: type[BaseModel], source: str, overrides: Sequence[str] = ()) -> str:
    set_keys = {parse_override(text)[0]: text for text in overrides}
    lines = []
    unions: dict[tuple, list] = {}  # a key whose every alternative failed: what each would accept
    for error in exc.errors(include_url=False):
        tagged = any(isinstance(p, str) and _UNION_TAG.match(p) and p not in ("function-after", "function-before")
                     for p in error["loc"])
        loc = tuple(p for p in error["loc"] if not (isinstance(p, str) and (_UNION_TAG.match(p) or p in (
            "function-after", "function-before"))))
        key = _dotted(loc)
        plain = ".".join(str(p) for p in loc if not isinstance(p, int))
        origin = next((f"--set {t}: " for k, t in set_keys.items()
                       if plain == k or plain.startswith(k + ".") or k.startswith(plain + ".")), "")
        if error["type"] == "extra_forbidden":
            allowed = _allowed_keys(model, loc[:-1])
            lines.append(f"{origin}{key}: unknown key; allowed here: {', '.join(allowed)}")
        elif error["type"] == "missing":
            lines.append(f"{origin}{key}: required key is missing")
        elif tagged and not isinstance(error["input"], dict) and len(loc) == len(error["loc"]) - 1:
            unions.setdefault((origin, key, repr(error["input"])), []).append(_accepts(error, model, loc))
        else:
            message = error["msg"].removeprefix("Value error, ")
            if isinstance(error["input"], dict):  # a whole section (a check across its keys): name it, not its dump
                lines.append(f"{origin}{key}: {message}")
            else:
                lines.append(f"{origin}{key} = {error['input']!r}: {message}")
    for (origin, key, value), accepts in unions.items():
        lines.append(f"{origin}{key} = {value}: give " + " or ".join(dict.fromkeys(accepts)))
    return f"{config_label(source)}: " + "; ".join(dict.fromkeys(lines))


def validate(model: type[BaseModel], raw: dict, source: str, overrides: Sequence[str] = ()) -> BaseModel:
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, model, source, overrides)) from None


def dump(config: BaseModel) -> dict:
    return config.model_dump(mode="json")


__all__ = [
    "Strict", "GravityLocation", "RobustConfig", "FactorEntry", "SolverConfig", "check_gravity",
    "gravity_value", "load_raw", "validate", "dump", "field_validator", "PACKAGED_CONFIGS",
]
