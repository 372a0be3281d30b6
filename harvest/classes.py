"""The taxonomy (labels/classes.yaml): class ids, names, aliases, colours and protected classes.

Every other dataset names things its own way ("life_saving_appliances", "Drowning person", "jetski").
A :class:`Taxonomy` resolves such names onto our ids through the aliases in the yaml and an explicit
class map (``"jetski=boat,life_saving_appliances=buoy"``), and says clearly which names it could not
place, so an import never guesses.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from harvest.resources import bundled

DEFAULT_CLASSES_FILE = bundled("labels", "classes.yaml")


DROP_TARGETS = {"-", "ignore", "drop"}


class TaxonomyError(ValueError):
    """The classes file, a class map or a class name is wrong; the message says which and why."""


def normalise_name(name: str) -> str:
    """Case, spaces, hyphens and underscores do not distinguish class names."""
    return re.sub(r"[\s_\-]+", " ", str(name).strip().lower())


@dataclass(frozen=True)
class ClassInfo:
    id: int
    name: str
    colour: str
    aliases: tuple[str, ...] = ()
    protected: bool = False


@dataclass(frozen=True)
class Taxonomy:
    """The ordered classes; ``classes[i].id == i``."""

    classes: tuple[ClassInfo, ...]
    source: str = "<memory>"
    _lookup: dict[str, int] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        lookup: dict[str, int] = {}
        for info in self.classes:
            for label in (info.name, *info.aliases):
                key = normalise_name(label)
                if key in lookup and lookup[key] != info.id:
                    other = self.classes[lookup[key]].name
                    raise TaxonomyError(
                        f"{self.source}: name {label!r} is given to both {other!r} and {info.name!r}"
                    )
                lookup[key] = info.id
        self._lookup.update(lookup)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.classes]

    @property
    def protected_ids(self) -> tuple[int, ...]:
        return tuple(c.id for c in self.classes if c.protected)

    @property
    def colours(self) -> list[str]:
        return [c.colour for c in self.classes]

    def __len__(self) -> int:
        return len(self.classes)

    def name(self, class_id: int) -> str:
        if not 0 <= int(class_id) < len(self.classes):
            raise TaxonomyError(f"class id {class_id} is outside 0..{len(self.classes) - 1} ({self.source})")
        return self.classes[int(class_id)].name

    def lookup(self, name: str) -> int | None:
        """The id of a class name or alias, or None when the taxonomy does not know it."""
        return self._lookup.get(normalise_name(name))

    def resolve(self, name: str) -> int:
        """The id of a class name or alias; TaxonomyError naming the known classes otherwise."""
        found = self.lookup(name)
        if found is None:
            raise TaxonomyError(f"unknown class {name!r}; known classes: {', '.join(self.names)}")
        return found

    def map_names(self, names, class_map: dict[str, str] | None = None) -> dict[str, int | None]:
        """Map foreign class names onto ids: the class map first, then names and aliases.

        A class map target of ``-`` (or ``ignore``) maps a name to None: its boxes are dropped.
        Raises one TaxonomyError listing every name that maps nowhere, with the fix to apply.
        """
        class_map = {normalise_name(k): v for k, v in (class_map or {}).items()}
        mapping: dict[str, int | None] = {}
        missing: list[str] = []
        for name in names:
            target = class_map.get(normalise_name(name), name)
            if str(target).strip().lower() in DROP_TARGETS:
                mapping[name] = None
                continue
            found = self.lookup(target)
            if found is None:
                missing.append(str(name))
            else:
                mapping[name] = found
        if missing:
            example = ",".join(f"{m}=<class>" for m in missing[:3])
            raise TaxonomyError(
                f"no class for {', '.join(repr(m) for m in missing)}; known classes: {', '.join(self.names)}. "
                f"Map them with --class-map \"{example}\" (<class> '-' drops those boxes) "
                f"or add an alias to {self.source}"
            )
        return mapping


def parse_class_map(text: str | None) -> dict[str, str]:
    """``"jetski=boat, life_saving_appliances=buoy"`` -> {"jetski": "boat", ...} (source=target pairs)."""
    out: dict[str, str] = {}
    if not text:
        return out
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        source, sep, target = part.partition("=")
        if not sep or not source.strip() or not target.strip():
            raise TaxonomyError(f"class map entry {part!r} is not of the form source=target")
        out[source.strip()] = target.strip()
    return out


def load_taxonomy(path: str | Path | None = None) -> Taxonomy:
    """Read labels/classes.yaml (or ``path``) into a Taxonomy, with errors that name the file."""
    path = Path(path) if path is not None else DEFAULT_CLASSES_FILE
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8-sig"))
    except OSError as exc:
        raise TaxonomyError(f"{path}: cannot read the classes file ({exc.strerror or exc})") from None
    except yaml.YAMLError as exc:
        raise TaxonomyError(f"{path}: not valid YAML ({exc})") from None
    entries = data.get("classes") if isinstance(data, dict) else None
    if not isinstance(entries, list) or not entries:
        raise TaxonomyError(f"{path}: expected a non-empty 'classes:' list")
    infos = []
    for i, entry in enumerate(entries):
        if isinstance(entry, str):
            entry = {"name": entry}
        if not isinstance(entry, dict) or not entry.get("name"):
            raise TaxonomyError(f"{path}: class {i} has no name")
        aliases = entry.get("aliases") or []
        if not isinstance(aliases, list):
            raise TaxonomyError(f"{path}: aliases of {entry['name']!r} must be a list")
        infos.append(
            ClassInfo(
                id=i,
                name=str(entry["name"]),
                colour=str(entry.get("colour", _fallback_colour(i))),
                aliases=tuple(str(a) for a in aliases),
                protected=bool(entry.get("protected", False)),
            )
        )
    return Taxonomy(tuple(infos), source=str(path))


def _fallback_colour(i: int) -> str:
    palette = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f"]
    return palette[i % len(palette)]
