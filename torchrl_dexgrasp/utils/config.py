"""Recipe configs from the dataclasses: hydra structured configs, one-line errors for bad overrides."""

from __future__ import annotations

import dataclasses
import difflib
import typing
from collections.abc import Sequence

#: command-line keys that are not settings of the schema
_HYDRA_KEYS = ("hydra", "preset")


def schema_paths(schema) -> dict[str, bool]:
    """Every settable dotted path of a dataclass tree -> whether it is a free-form mapping (any key below)."""
    out: dict[str, bool] = {}
    hints = typing.get_type_hints(schema)
    for f in dataclasses.fields(schema):
        kind = hints[f.name]
        if dataclasses.is_dataclass(kind):
            out[f.name] = False
            out.update({f"{f.name}.{k}": v for k, v in schema_paths(kind).items()})
        else:
            origin = typing.get_origin(kind)
            out[f.name] = origin is dict or kind is dict
    return out


def check_overrides(schema, overrides: Sequence[str], prog: str, groups: dict[str, Sequence[str]] | None = None
                    ) -> None:  # fmt: skip
    """Refuse, in one line, a command-line override whose key the schema does not have or whose
    value its field cannot take; ``groups``: the recipe's config groups over schema fields (``optim``)
    and their options, where ``optim=<option>`` picks one.

    Raises:
        SystemExit: e.g. ``"ppo: unknown setting 'kl'; did you mean 'optim.kl'?"``.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf

    paths = schema_paths(schema)
    for arg in overrides:
        if "=" not in arg or arg.startswith("-"):
            continue
        key, value = arg.split("=", 1)
        key = key.lstrip("+~")
        if key.split(".")[0] in _HYDRA_KEYS or "/" in key:
            continue
        if groups and key in groups:
            if value not in groups[key]:
                raise SystemExit(f"{prog}: {key}={value}: no such {key} preset; the options are "
                                 f"{', '.join(groups[key])} (or set its fields, e.g. {key}.<field>=...)")  # fmt: skip
            continue
        parts = key.split(".")
        known = any(".".join(parts[:i]) in paths and (i == len(parts) or paths[".".join(parts[:i])])
                    for i in range(1, len(parts) + 1))  # fmt: skip
        if not known:
            leaves = [p for p in paths if p.split(".")[-1] == parts[-1]]
            close = leaves or difflib.get_close_matches(key, list(paths), n=3, cutoff=0.6)
            parent = ".".join(parts[:-1])
            group = sorted(p[len(parent) + 1:] for p in paths if parent and p.startswith(parent + ".")
                           and "." not in p[len(parent) + 1:])  # fmt: skip
            hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
            if not close and group:
                hint = f"; {parent} has {', '.join(group)}"
            raise SystemExit(f"{prog}: unknown setting {key!r}{hint}")
        if "${" in value or arg.startswith("~"):
            continue
        try:  # the field's type, checked as hydra will (its own parser reads the value), before any work
            parsed = OverridesParser.create().parse_overrides([f"{key}={value}"])[0].value()
            OmegaConf.update(OmegaConf.structured(schema), key, parsed, merge=True)
        except Exception as err:
            raise SystemExit(f"{prog}: {key}={value}: {str(err).splitlines()[0]}") from None
