"""Experiments as data: which jobs an experiment runs, under which profile and protocols.

An experiment (``conf/experiment/<name>.yaml``) is a job matrix::

    protocols  x  methods  x  variants  x  grid axes  x  seeds

* ``protocols``: named sets of flat run-config overrides, one per protocol the experiment
  runs under (``paper: {}``, ``credible: {protocol: credible}``); they come from the
  top-level ``protocols:`` block of ``conf/experiments.yaml`` and a profile (or an
  experiment) picks some with ``select_protocols``.  None: one unnamed protocol;
* ``methods``: strategy names (federated or pooled), or a mapping of method labels to
  overrides that name the strategy (``hierfedcea-no-trust: {strategy: hierfedcea,
  aggregation.trust: false}``);
* ``variants``: named sets of flat run-config overrides (e.g. ``no-trust:
  {aggregation.trust: false}``), crossed with every method (none: one unnamed variant);
  ``variant_methods: {variant: [method, ...]}`` restricts a variant to some methods (an
  attack on the cluster tier means nothing to a method without one);
* ``grid``: axes ``{flat key: [values]}`` crossed with everything (e.g.
  ``fleet.heterogeneity: [iid, ..., full]``);
* ``overrides``: flat overrides common to every job of the experiment;
* ``seeds``.

A job's overrides are applied in the order experiment overrides, protocol, method, variant,
grid axes, seed: a protocol's keys win over the experiment's and the profile's common
overrides (a profile changes a protocol through its own ``protocols:`` block), and methods,
variants and axes win over the protocol.

A *profile* (``quick`` or ``full``) is a block of the same keys, deep-merged over the
experiment's own definition: first the common block of ``conf/experiments.yaml``, then the
experiment's ``profiles.<name>`` block.  Every job is then one fully resolved
:class:`~hierfedcea.config.RunConfig`; jobs of different experiments (or protocols) with the
same resolved configuration are run once and shared (:func:`plan_jobs`).  A profile block
may also name ``select_variants`` / ``select_protocols``: the subset it runs (e.g. a smaller
quick profile).
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from hierfedcea.config import (
    FEDERATED_STRATEGIES,
    NON_FEDERATED_METHODS,
    RunConfig,
    to_run_config,
    with_overrides,
)
from hierfedcea.errors import ConfigError

__all__ = [
    "Cell",
    "ExperimentSpec",
    "JobSpec",
    "Plan",
    "Row",
    "deep_merge",
    "plan_jobs",
    "spec_from_mapping",
]

Scalar = bool | int | float | str
Overrides = tuple[tuple[str, Scalar], ...]

#: Keys that never make two jobs different (where they write, how they are grouped).
_IGNORED_KEYS = ("output-dir", "jobs")


def _scalar(key: str, value: Any) -> Scalar:
    if isinstance(value, bool | int | float | str):
        return value
    raise ConfigError(f"override {key} must be a bool, int, float or str. Found {value!r}")


def _overrides(data: Mapping[str, Any] | None, where: str) -> Overrides:
    if data is None:
        return ()
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where} must be a mapping of flat run-config keys. Found {data!r}")
    return tuple(sorted((str(k), _scalar(f"{where}.{k}", v)) for k, v in data.items()))


def deep_merge(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` updated by ``top``, merging nested mappings (lists and scalars replace)."""
    out = dict(base)
    for key, value in top.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = value
    return out


class Cell(NamedTuple):
    """One job of an experiment's matrix: its labels and its flat overrides."""

    protocol: str
    method: str
    variant: str
    axes: tuple[tuple[str, Scalar], ...]
    seed: int
    overrides: Overrides


def _check_names(kind: str, experiment: str, names: Sequence[str]) -> None:
    if not names or len(set(names)) != len(names) or any("/" in n for n in names):
        raise ConfigError(
            f"experiment {experiment}: {kind} names must be distinct, without '/'. "
            f"Found {list(names)!r}"
        )


@dataclass(frozen=True)
class ExperimentSpec:
    """One experiment's job matrix under one profile (see the module docstring).

    Parameters
    ----------
    name : str
        Experiment name (``table2``, ``heterogeneity``, ...).
    title : str
        Human title for the report.
    methods : tuple of (str, overrides)
        Method labels and their overrides (each names its ``strategy``).
    variants : tuple of (str, overrides)
        Named override sets crossed with every method; ``(("", ()),)`` for none.
    grid : tuple of (str, tuple)
        Axes: flat key and its values.
    overrides : tuple of (str, scalar)
        Flat overrides of every job.
    seeds : tuple of int
        Seeds.
    analysis : tuple of (str, scalar)
        Parameters of the experiment's analysis (thresholds, fractions, ...).
    protocols : tuple of (str, overrides)
        Named protocols and their overrides; ``(("", ()),)`` for none.
    variant_methods : tuple of (str, tuple of str)
        Variants restricted to some methods (the others cross every method).
    """

    name: str
    title: str
    methods: tuple[tuple[str, Overrides], ...]
    variants: tuple[tuple[str, Overrides], ...] = (("", ()),)
    grid: tuple[tuple[str, tuple[Scalar, ...]], ...] = ()
    overrides: Overrides = ()
    seeds: tuple[int, ...] = (0,)
    analysis: Overrides = ()
    protocols: tuple[tuple[str, Overrides], ...] = (("", ()),)
    variant_methods: tuple[tuple[str, tuple[str, ...]], ...] = ()

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name:
            raise ConfigError(
                f"experiment name must be non-empty, without '/'. Found {self.name!r}"
            )
        known = FEDERATED_STRATEGIES + NON_FEDERATED_METHODS
        strategies = [dict(o).get("strategy") for _, o in self.methods]
        if not self.methods or any(s not in known for s in strategies):
            raise ConfigError(
                f"experiment {self.name}: every method must name a strategy among {known}. "
                f"Found {[m for m, _ in self.methods]!r} -> {strategies!r}"
            )
        labels = [m for m, _ in self.methods]
        if len(set(labels)) != len(labels):
            raise ConfigError(f"experiment {self.name}: method labels repeat: {labels!r}")
        if not self.seeds or any(
            isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in self.seeds
        ):
            raise ConfigError(
                f"experiment {self.name}: seeds must be ints >= 0. Found {list(self.seeds)!r}"
            )
        _check_names("variant", self.name, [v for v, _ in self.variants])
        _check_names("protocol", self.name, [p for p, _ in self.protocols])
        for key, values in self.grid:
            if not values:
                raise ConfigError(f"experiment {self.name}: grid axis {key} has no values")
        for variant, methods in self.variant_methods:
            unknown = sorted(set(methods) - set(labels))
            if variant not in {v for v, _ in self.variants} or unknown or not methods:
                raise ConfigError(
                    f"experiment {self.name}: variant_methods.{variant} must name a variant "
                    f"and some of its methods {labels}. Found {list(methods)!r}"
                )

    def cells(self) -> list[Cell]:
        """Every job of the matrix, in a stable order (protocol outermost)."""
        keys = [k for k, _ in self.grid]
        only = dict(self.variant_methods)
        out = []
        for protocol, rules in self.protocols:
            for method, own in self.methods:
                for variant, extra in self.variants:
                    if variant in only and method not in only[variant]:
                        continue
                    for values in itertools.product(*(v for _, v in self.grid)):
                        axes = tuple(zip(keys, values, strict=True))
                        for seed in self.seeds:
                            merged = dict(self.overrides)
                            for layer in (rules, own, extra, axes):
                                merged.update(layer)
                            merged["seed"] = seed
                            cell = Cell(
                                protocol, method, variant, axes, seed, tuple(sorted(merged.items()))
                            )
                            out.append(cell)
        return out


def _tuple(value: Any, where: str) -> tuple[Any, ...]:
    if value is None:
        return ()
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise ConfigError(f"{where} must be a list. Found {value!r}")
    return tuple(value)


def _methods(data: Any, name: str) -> tuple[tuple[str, Overrides], ...]:
    if isinstance(data, Mapping):
        return tuple((str(m), _overrides(o, f"{name}.methods.{m}")) for m, o in data.items())
    return tuple((str(m), (("strategy", str(m)),)) for m in _tuple(data, f"{name}.methods"))


def spec_from_mapping(
    name: str, data: Mapping[str, Any], profile: str, common: Mapping[str, Any] | None = None
) -> ExperimentSpec:
    """Build an experiment's spec for ``profile`` from its YAML mapping.

    ``common`` is the profile's block shared by every experiment; the experiment's own
    ``profiles[profile]`` block is merged over the definition and ``common`` is merged
    under it.

    Raises
    ------
    ConfigError
        On an unknown profile or key, or an invalid matrix.
    """
    profiles = data.get("profiles") or {}
    if profile not in profiles and common is None:
        raise ConfigError(f"experiment {name}: unknown profile {profile!r}")
    definition = {k: v for k, v in data.items() if k != "profiles"}
    merged = deep_merge(common or {}, definition)
    merged = deep_merge(merged, profiles.get(profile) or {})
    allowed = {"title", "methods", "variants", "grid", "overrides", "seeds", "analysis"}
    allowed |= {"select_variants", "protocols", "select_protocols", "variant_methods"}
    unknown = sorted(set(merged) - allowed)
    if unknown:
        raise ConfigError(f"experiment {name}: unknown keys {unknown}; allowed {sorted(allowed)}")
    variants = _named_overrides(merged, "variants", name)
    protocols = _named_overrides(merged, "protocols", name)
    restrict = merged.get("variant_methods") or {}
    if not isinstance(restrict, Mapping):
        raise ConfigError(
            f"experiment {name}: variant_methods must be a mapping. Found {restrict!r}"
        )
    selected = {v for v, _ in variants}
    variant_methods = tuple(
        (str(v), tuple(str(m) for m in _tuple(ms, f"{name}.variant_methods.{v}")))
        for v, ms in restrict.items()
        if v in selected or v not in (merged.get("variants") or {})  # unknown ones fail later
    )
    grid_data = merged.get("grid") or {}
    if not isinstance(grid_data, Mapping):
        raise ConfigError(f"experiment {name}: grid must be a mapping. Found {grid_data!r}")
    grid = tuple(
        (str(k), tuple(_scalar(f"{name}.grid.{k}", x) for x in _tuple(v, f"{name}.grid.{k}")))
        for k, v in grid_data.items()
    )
    return ExperimentSpec(
        name=name,
        title=str(merged.get("title", name)),
        methods=_methods(merged.get("methods"), name),
        variants=variants,
        grid=grid,
        overrides=_overrides(merged.get("overrides"), f"{name}.overrides"),
        seeds=tuple(_tuple(merged.get("seeds", [0]), f"{name}.seeds")),
        analysis=_overrides(merged.get("analysis"), f"{name}.analysis"),
        protocols=protocols,
        variant_methods=variant_methods,
    )


def _named_overrides(
    merged: Mapping[str, Any], key: str, name: str
) -> tuple[tuple[str, Overrides], ...]:
    """``variants`` or ``protocols``: named override sets, restricted by ``select_<key>``."""
    data = merged.get(key) or {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"experiment {name}: {key} must be a mapping. Found {data!r}")
    select = merged.get(f"select_{key}")
    if select is not None:
        chosen = _tuple(select, f"{name}.select_{key}")
        unknown = sorted(set(chosen) - set(data))
        if unknown:
            raise ConfigError(f"experiment {name}: select_{key} names unknown {unknown}")
        data = {k: v for k, v in data.items() if k in set(chosen)}
    return tuple((str(k), _overrides(v, f"{name}.{key}.{k}")) for k, v in data.items()) or (
        ("", ()),
    )


# ---------------------------------------------------------------------------- jobs
@dataclass(frozen=True)
class JobSpec:
    """One job to run: a name and its flat overrides of the default :class:`RunConfig`."""

    name: str
    overrides: Overrides

    @property
    def config(self) -> RunConfig:
        """The validated configuration."""
        return with_overrides(RunConfig(), dict(self.overrides))

    @property
    def kind(self) -> str:
        """``"federated"`` or ``"pooled"``."""
        name = dict(self.overrides).get("strategy", RunConfig().strategy.name)
        return "pooled" if name in NON_FEDERATED_METHODS else "federated"


@dataclass(frozen=True)
class Row:
    """One job as one experiment sees it: its labels and the job that computes it."""

    experiment: str
    method: str
    variant: str
    axes: tuple[tuple[str, Scalar], ...]
    seed: int
    job: str
    protocol: str = ""

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return {
            "experiment": self.experiment,
            "protocol": self.protocol,
            "method": self.method,
            "variant": self.variant,
            "axes": dict(self.axes),
            "seed": self.seed,
            "job": self.job,
        }


@dataclass(frozen=True)
class Plan:
    """The deduplicated jobs of some experiments and each experiment's rows."""

    jobs: tuple[JobSpec, ...]
    rows: tuple[Row, ...]
    experiments: tuple[ExperimentSpec, ...] = field(default=())

    def rows_of(self, experiment: str) -> list[Row]:
        """The rows of one experiment."""
        return [r for r in self.rows if r.experiment == experiment]


def _label(value: Scalar, key: str) -> str:
    if isinstance(value, bool):
        return f"{key.rsplit('.', 1)[-1]}-{str(value).lower()}"
    if isinstance(value, int | float):
        return f"{key.rsplit('.', 1)[-1]}{value:g}"
    return str(value)


def _identity(overrides: Overrides) -> str:
    """Canonical identity of a job: its resolved run config, without where it writes."""
    flat = to_run_config(with_overrides(RunConfig(), dict(overrides)))
    return json.dumps({k: v for k, v in flat.items() if k not in _IGNORED_KEYS}, sort_keys=True)


def plan_jobs(experiments: Sequence[ExperimentSpec]) -> Plan:
    """Every job of ``experiments``, each distinct resolved configuration once.

    Job names are ``[<protocol>-]<method>[-<variant>][-<axis value>...]-seed<k>`` (a variant
    without overrides is not named); a name already taken by a different configuration gets
    the experiment's name appended.
    """
    by_identity: dict[str, JobSpec] = {}
    names: set[str] = set()
    rows: list[Row] = []
    for exp in experiments:
        plain = {v for v, o in exp.variants if not o}
        for protocol, method, variant, axes, seed, overrides in exp.cells():
            identity = _identity(overrides)
            job = by_identity.get(identity)
            if job is None:
                parts = [
                    protocol,
                    method,
                    "" if variant in plain else variant,
                    *(_label(v, k) for k, v in axes),
                    f"seed{seed}",
                ]
                name = "-".join(p for p in parts if p)
                if name in names:
                    name = f"{name}-{exp.name}"
                if name in names:
                    raise ConfigError(f"two different jobs are both called {name!r}")
                job = JobSpec(name, overrides)
                by_identity[identity] = job
                names.add(name)
            rows.append(Row(exp.name, method, variant, axes, seed, job.name, protocol))
    return Plan(tuple(by_identity.values()), tuple(rows), tuple(experiments))
