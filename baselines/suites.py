"""Benchmark suites: versioned, frozen lists of scenarios and seeds.

A :class:`Suite` names the scenarios (built-in name and parameters, or a scenario file) and the
seeds every policy is scored on. Built-in suites never change under the same ``(name,
version)``: :meth:`Suite.digest` hashes the resolved scenarios and seeds, and the test suite pins
the digest of every built-in, so a change to a built-in scenario that would silently change
published results fails until the suite's version is bumped. Custom suites come from scenario
files (:meth:`Suite.from_files`) or a TOML suite file (:func:`read_suite_file`).

Suite file format::

    name = "my_suite"
    version = 1
    description = "optional"
    seeds = [0, 1, 2]                 # default seeds of every entry

    [[scenarios]]
    scenario = "circle_swap"          # a built-in name, or a scenario file path
    params = { n = 4 }                # optional: built-in parameters
    label = "circle_swap_4"           # optional: name in tables (default: the scenario)
    seeds = [0]                       # optional: this entry's own seeds
    seed_param = "seed"               # optional: parameter set to the episode seed

Relative scenario paths are relative to the suite file.
"""

from __future__ import annotations

import hashlib
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from panelnav.envs.scenario import Scenario, ScenarioError
from panelnav.envs.scenario_io import dumps_scenario
from panelnav.envs.scenario_library import BUILTINS, load_scenario


class SuiteError(ValueError):
    """A suite definition is malformed; the message names the field."""


def _seeds(path: str, value: Any) -> tuple[int, ...]:
    if isinstance(value, str | bytes) or not hasattr(value, "__iter__"):
        raise SuiteError(f"{path}: expected a list of integer seeds, got {value!r}")
    seeds = tuple(value)
    for s in seeds:
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise SuiteError(f"{path}: seeds must be integers >= 0, got {s!r}")
    if not seeds:
        raise SuiteError(f"{path}: needs at least one seed")
    if len(set(seeds)) != len(seeds):
        raise SuiteError(f"{path}: repeated seeds in {list(seeds)}")
    return seeds


@dataclass(frozen=True)
class ScenarioEntry:
    """One scenario of a suite."""

    scenario: str
    """A built-in scenario name or a path to a scenario TOML file."""
    params: tuple[tuple[str, Any], ...] = ()
    """Built-in parameters as sorted ``(name, value)`` pairs (a dict is accepted and sorted)."""
    label: str = ""
    """Name in tables and file names (default: the scenario name, or the file's stem)."""
    seeds: tuple[int, ...] | None = None
    """This entry's seeds (default: the suite's)."""
    seed_param: str | None = None
    """If set, the built-in parameter that receives the episode seed, so every seed is a new
    layout (e.g. ``"seed"`` for ``random_clutter``)."""

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, str | Path) or not str(self.scenario):
            raise SuiteError(f"scenario: expected a name or a path, got {self.scenario!r}")
        object.__setattr__(self, "scenario", str(self.scenario))
        params = self.params
        if isinstance(params, Mapping):
            params = tuple(sorted(params.items()))
        try:
            params = tuple((str(k), v) for k, v in params)
        except (TypeError, ValueError):
            raise SuiteError(f"params: expected a table of name = value, got {params!r}") from None
        object.__setattr__(self, "params", params)
        if self.is_builtin:
            if self.seed_param is not None and not isinstance(self.seed_param, str):
                raise SuiteError(f"seed_param: expected a parameter name, got {self.seed_param!r}")
        elif params or self.seed_param:
            raise SuiteError(
                f"{self.scenario}: params and seed_param apply only to built-in scenarios"
            )
        if self.seeds is not None:
            object.__setattr__(
                self, "seeds", _seeds(f"{self.label or self.scenario}.seeds", self.seeds)
            )
        if not self.label:
            name = self.scenario if self.is_builtin else Path(self.scenario).stem
            object.__setattr__(self, "label", name)
        if not isinstance(self.label, str):
            raise SuiteError(f"label: expected a string, got {self.label!r}")

    @property
    def is_builtin(self) -> bool:
        """Whether ``scenario`` names a built-in (otherwise it is a file)."""
        return self.scenario in BUILTINS

    @property
    def params_dict(self) -> dict[str, Any]:
        """``params`` as a dict."""
        return dict(self.params)

    def resolve(self, seed: int) -> Scenario:
        """The scenario of the episode with ``seed`` (a new layout per seed if ``seed_param``)."""
        if not self.is_builtin:
            return load_scenario(self.scenario)
        params = self.params_dict
        if self.seed_param:
            params[self.seed_param] = int(seed)
        return load_scenario(self.scenario, **params)

    def describe(self) -> dict[str, Any]:
        """A JSON-ready description of the entry."""
        return {
            "label": self.label,
            "scenario": self.scenario,
            "params": self.params_dict,
            "seeds": list(self.seeds) if self.seeds is not None else None,
            "seed_param": self.seed_param,
        }


@dataclass(frozen=True)
class Suite:
    """A named, versioned, frozen set of scenarios and seeds."""

    name: str
    """Suite name, e.g. ``standard``."""
    version: int
    """Bumped whenever the suite's content changes (its scenarios, parameters or seeds)."""
    entries: tuple[ScenarioEntry, ...]
    """The scenarios, in table order."""
    seeds: tuple[int, ...] = (0,)
    """Seeds of every entry that has none of its own."""
    description: str = ""
    """One line for listings."""
    _digest_cache: dict[str, str] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise SuiteError(f"name: expected a non-empty string, got {self.name!r}")
        if isinstance(self.version, bool) or not isinstance(self.version, int) or self.version < 1:
            raise SuiteError(f"version: expected an integer >= 1, got {self.version!r}")
        entries = tuple(self.entries)
        if not entries:
            raise SuiteError("scenarios: a suite needs at least one scenario")
        for i, entry in enumerate(entries):
            if not isinstance(entry, ScenarioEntry):
                raise SuiteError(f"scenarios[{i}]: expected a ScenarioEntry, got {entry!r}")
        labels = [e.label for e in entries]
        repeated = sorted({x for x in labels if labels.count(x) > 1})
        if repeated:
            raise SuiteError(f"scenarios: labels must be unique, repeated: {repeated}")
        object.__setattr__(self, "entries", entries)
        object.__setattr__(self, "seeds", _seeds("seeds", self.seeds))

    @property
    def id(self) -> str:
        """``name@version``."""
        return f"{self.name}@{self.version}"

    def seeds_of(self, entry: ScenarioEntry) -> tuple[int, ...]:
        """The seeds ``entry`` is run with."""
        return entry.seeds if entry.seeds is not None else self.seeds

    def episodes(self) -> Iterator[tuple[ScenarioEntry, int]]:
        """Every ``(entry, seed)`` of the suite, in order."""
        for entry in self.entries:
            for seed in self.seeds_of(entry):
                yield entry, seed

    @property
    def n_episodes(self) -> int:
        """Episodes per policy and dynamics model."""
        return sum(len(self.seeds_of(e)) for e in self.entries)

    def with_seeds(self, seeds: Sequence[int]) -> Suite:
        """A copy run with ``seeds`` for every entry; named ``NAME+seeds`` so that its results
        are never mistaken for the frozen suite's."""
        entries = tuple(
            ScenarioEntry(e.scenario, e.params, e.label, None, e.seed_param) for e in self.entries
        )
        return Suite(f"{self.name}+seeds", self.version, entries, tuple(seeds), self.description)

    def first_seeds(self, count: int) -> Suite:
        """A copy with only the first ``count`` seeds of every entry (named ``NAME[:count]``)."""
        if isinstance(count, bool) or not isinstance(count, int) or count < 1:
            raise SuiteError(f"episodes per scenario: expected an integer >= 1, got {count!r}")
        entries = []
        for e in self.entries:
            available = self.seeds_of(e)
            if count > len(available):
                raise SuiteError(
                    f"episodes per scenario: {e.label} has only {len(available)} seeds "
                    f"in {self.id}; asked for {count} (use explicit seeds instead)"
                )
            entries.append(
                ScenarioEntry(e.scenario, e.params, e.label, available[:count], e.seed_param)
            )
        return Suite(
            f"{self.name}[:{count}]", self.version, tuple(entries), self.seeds, self.description
        )

    def digest(self) -> str:
        """SHA-256 (first 16 hex digits) of the suite's content: the TOML of every resolved
        scenario with its label and seed. Equal digests mean identical tasks."""
        if "value" not in self._digest_cache:
            hasher = hashlib.sha256()
            for entry, seed in self.episodes():
                hasher.update(f"{entry.label}\0{seed}\0".encode())
                hasher.update(dumps_scenario(entry.resolve(seed)).encode())
            self._digest_cache["value"] = hasher.hexdigest()[:16]
        return self._digest_cache["value"]

    def describe(self) -> dict[str, Any]:
        """A JSON-ready description of the suite."""
        return {
            "name": self.name,
            "version": self.version,
            "description": self.description,
            "seeds": list(self.seeds),
            "scenarios": [e.describe() for e in self.entries],
        }

    @classmethod
    def from_files(
        cls,
        name: str,
        paths: Sequence[str | Path],
        seeds: Sequence[int] = (0,),
        version: int = 1,
        description: str = "",
    ) -> Suite:
        """A suite of scenario TOML files, each run with ``seeds``. Every file is read and
        validated now, so a bad file fails here with the field that is wrong."""
        entries = []
        for path in paths:
            path = Path(path)
            load_scenario(path)  # validate eagerly
            entries.append(ScenarioEntry(str(path.resolve()), label=path.stem))
        return cls(name, version, tuple(entries), tuple(seeds), description)


_ENTRY_KEYS = {"scenario", "params", "label", "seeds", "seed_param"}
_SUITE_KEYS = {"name", "version", "description", "seeds", "scenarios"}


def suite_from_dict(data: Mapping[str, Any], base_dir: str | Path = ".") -> Suite:
    """Build a suite from a parsed suite file (see the module docstring for the format)."""
    unknown = sorted(set(data) - _SUITE_KEYS)
    if unknown:
        raise SuiteError(f"{unknown[0]}: unknown key (known: {', '.join(sorted(_SUITE_KEYS))})")
    for key in ("name", "scenarios"):
        if key not in data:
            raise SuiteError(f"{key}: missing required key")
    scenarios = data["scenarios"]
    if not isinstance(scenarios, list):
        raise SuiteError(f"scenarios: expected an array of tables, got {scenarios!r}")
    entries = []
    for i, item in enumerate(scenarios):
        path = f"scenarios[{i}]"
        if not isinstance(item, dict):
            raise SuiteError(f"{path}: expected a table, got {item!r}")
        unknown = sorted(set(item) - _ENTRY_KEYS)
        if unknown:
            raise SuiteError(f"{path}.{unknown[0]}: unknown key")
        if "scenario" not in item:
            raise SuiteError(f"{path}.scenario: missing required key")
        scenario = item["scenario"]
        if not isinstance(scenario, str):
            raise SuiteError(f"{path}.scenario: expected a string, got {scenario!r}")
        if scenario not in BUILTINS:
            file = Path(scenario)
            if not file.is_absolute():
                file = Path(base_dir) / file
            scenario = str(file.resolve())
        try:
            entry = ScenarioEntry(
                scenario,
                item.get("params", {}),
                item.get("label", ""),
                item.get("seeds"),
                item.get("seed_param"),
            )
            for seed in (entry.seeds or (0,))[:1]:
                entry.resolve(seed)  # validate the scenario (and its parameters) now
        except (SuiteError, ScenarioError) as error:
            raise SuiteError(f"{path}: {error}") from None
        entries.append(entry)
    return Suite(
        name=data["name"],
        version=data.get("version", 1),
        entries=tuple(entries),
        seeds=tuple(data.get("seeds", (0,))),
        description=data.get("description", ""),
    )


def read_suite_file(path: str | Path) -> Suite:
    """Load and validate a suite TOML file; errors name the file and the field."""
    path = Path(path)
    if not path.is_file():
        raise SuiteError(f"{path}: no such suite file")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise SuiteError(f"{path}: invalid TOML: {error}") from None
    try:
        return suite_from_dict(data, base_dir=path.parent)
    except SuiteError as error:
        raise SuiteError(f"{path}: {error}") from None


# -- built-in suites --------------------------------------------------------------------------

SUITES: dict[str, Suite] = {}
"""Built-in suites by name (each at its current version)."""

SUITE_DIGESTS: dict[str, str] = {}
"""The pinned :meth:`Suite.digest` of each built-in suite at its current version; the tests
check them, so changing a suite's content means bumping its version and its digest here."""


def _register(suite: Suite, digest: str) -> Suite:
    SUITES[suite.name] = suite
    SUITE_DIGESTS[suite.id] = digest
    return suite


_register(
    Suite(
        name="smoke",
        version=1,
        description="two tiny scenarios, two seeds: for tests and CI",
        entries=(
            ScenarioEntry("open_single", {"distance": 1.0}, label="open_single"),
            ScenarioEntry("circle_swap", {"n": 2, "radius": 0.6}, label="circle_swap_2"),
        ),
        seeds=(0, 1),
    ),
    digest="0430f57efb310e32",
)

_register(
    Suite(
        name="paper",
        version=1,
        description="the seed paper's three scenarios (Examples 1 and 2, hardware test)",
        entries=(
            ScenarioEntry("paper_example_1"),
            ScenarioEntry("paper_example_2"),
            ScenarioEntry("paper_hardware"),
        ),
        seeds=(0, 1, 2),
    ),
    digest="a3418ce092346521",
)

_register(
    Suite(
        name="standard",
        version=1,
        description="circle swaps of 4/8/16, corridor swap, crossing, doorway, random clutter "
        "with and without moving obstacles; 5 seeds each",
        entries=(
            ScenarioEntry("circle_swap", {"n": 4, "radius": 1.5}, label="circle_swap_4"),
            ScenarioEntry("circle_swap", {"n": 8, "radius": 2.0}, label="circle_swap_8"),
            ScenarioEntry("circle_swap", {"n": 16, "radius": 3.0}, label="circle_swap_16"),
            ScenarioEntry("corridor_swap"),
            ScenarioEntry("crossing"),
            ScenarioEntry("doorway"),
            ScenarioEntry(
                "random_clutter",
                {"n_robots": 4, "n_obstacles": 6, "n_moving": 0},
                label="clutter_static",
                seed_param="seed",
            ),
            ScenarioEntry(
                "random_clutter",
                {"n_robots": 4, "n_obstacles": 6, "n_moving": 2},
                label="clutter_moving",
                seed_param="seed",
            ),
        ),
        seeds=(0, 1, 2, 3, 4),
    ),
    digest="eedf878c41be2d06",
)


def get_suite(name_or_path: str | Path) -> Suite:
    """A built-in suite by name, or a suite file by path."""
    text = str(name_or_path)
    if text in SUITES:
        return SUITES[text]
    if text.endswith(".toml") or Path(text).is_file():
        return read_suite_file(text)
    raise SuiteError(f"suite: unknown suite {text!r} (built-ins: {', '.join(sorted(SUITES))})")


def list_suites() -> list[str]:
    """Names of the built-in suites."""
    return sorted(SUITES)


__all__ = [
    "SUITES",
    "SUITE_DIGESTS",
    "ScenarioEntry",
    "Suite",
    "SuiteError",
    "get_suite",
    "list_suites",
    "read_suite_file",
    "suite_from_dict",
]
