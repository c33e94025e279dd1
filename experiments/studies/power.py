"""``hwp power``: how many participants a held-out study needs to decide the lateral claim.

For every design (a number of participants) it simulates ``replicates`` whole held-out
studies: the drivers drive sessions A and B (:mod:`experiments.studies.manual`, B on a
leader script of its own), are personalized on A, and every pilot is validated on B
(:mod:`experiments.studies.heldout`); each study's verdicts are counted. All studies come
from one simulated population of ``max(participants) x replicates`` drivers: replicate
``r`` of every design uses drivers ``r * max(participants) + 0, 1, ...`` (random:N drivers
are independent draws, so the replicates are independent studies; the designs of one
replicate are nested, which makes the curves smoother than independent draws would).
The drives run once, on the one engine, through the runner; every stage resumes.
Outputs and how to read them: ``docs/validation.md`` ("power").
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import multiprocessing
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from controllers.profiles import save_profiles
from experiments.analysis.heldout import ENDPOINTS
from experiments.analysis.statistics import VERDICTS
from experiments.cli.options import add_runner_options, add_seed_option, integer, runner_options
from experiments.runner import RunnerOptions, output_lock
from experiments.studies.comparators import COMPARATORS, HEADLINE_COMPARATOR
from experiments.studies.heldout import VERDICT_FILE, run_heldout_validation
from experiments.studies.manual import run_manual_experiment, session_folder
from experiments.studies.population import NOISE_LEVELS, POPULATION_MODELS, check_human_model, parse_population
from hwp_env.errors import ConfigError
from hwp_env.io import OwnManifest, atomic_write_text, check_output, json_ready
from personalization.discovery import find_driver_logs
from personalization.pipeline import PersonalizationConfig, personalize
from personalization.provenance import fitted_provenance

__all__ = ["POWER_KINDS", "PowerArgs", "run_power", "power_table", "register"]

#: Population kinds a power analysis draws from (independent drivers; ``table2`` is one fixed set).
POWER_KINDS = ("random", "null", "uniform")
POWER_FILE = "power.csv"
REPLICATES_FILE = "power-replicates.csv"
MANIFEST_FILE = "power-manifest.json"
POWER_SCHEMA = "hwp.power/1"


@dataclass(frozen=True)
class PowerArgs:
    """The inputs of :func:`run_power` (the command's options).

    Attributes:
        population: the kind of drivers, one of :data:`POWER_KINDS` (``random`` also as
            ``random:N``; N is then ignored in favour of ``participants``).
        participants: the designs, numbers of participants (each >= 2).
        replicates: simulated studies per design.
        comparators: the pilots validated beside P (default: the headline comparator only).
        scenario_configs: ``{"free" | "following": overrides}`` of the scenarios (shortened
            scenarios in tests; :func:`~experiments.studies.manual.run_manual_experiment`).
    """

    population: str
    out: str
    participants: tuple[int, ...] = (8, 16, 32, 64, 128)
    replicates: int = 20
    seed: int = 0
    human_model: str = "eq5"
    noise: str = "literature"
    same_script: bool = False
    comparators: tuple[str, ...] = (HEADLINE_COMPARATOR,)
    options: RunnerOptions = field(default_factory=RunnerOptions)
    progress: bool = True
    scenario_configs: Mapping[str, Mapping[str, Any]] | None = None


def _check(args: PowerArgs) -> str:
    """The population kind; every input checked before anything is driven."""
    kind = args.population.partition(":")[0]
    if kind not in POWER_KINDS:
        raise ConfigError(f"--population {args.population!r}: a power analysis draws independent drivers; use one "
                          f"of {', '.join(POWER_KINDS)}")
    check_human_model(args.human_model)
    if args.noise not in NOISE_LEVELS:
        raise ConfigError(f"--noise {args.noise!r} must be one of {', '.join(NOISE_LEVELS)}")
    designs = list(args.participants)
    if not designs or any(isinstance(n, bool) or not isinstance(n, int) or n < 2 for n in designs) \
            or len(set(designs)) != len(designs):
        raise ConfigError(f"--participants {','.join(map(str, designs))} must list distinct integers >= 2, "
                          "e.g. 8,16,32")
    if isinstance(args.replicates, bool) or not isinstance(args.replicates, int) or args.replicates < 1:
        raise ConfigError(f"--replicates {args.replicates!r} must be a positive integer")
    unknown = [c for c in args.comparators if c not in COMPARATORS[1:]]
    if unknown:
        raise ConfigError(f"--comparators: unknown comparator {unknown[0]!r}; choose from {', '.join(COMPARATORS[1:])}")
    parse_population(f"{kind}:{max(designs) * args.replicates}")  # the population's size limit
    return kind


def _inputs(args: PowerArgs, kind: str) -> dict[str, Any]:
    return {"schema": POWER_SCHEMA, "population": kind, "participants": sorted(args.participants),
            "replicates": args.replicates, "seed": args.seed, "human_model": args.human_model, "noise": args.noise,
            "same_script": args.same_script, "comparators": sorted(args.comparators),
            "scenario_configs": json_ready(args.scenario_configs or {})}


def _check_manifest(out: Path, inputs: dict[str, Any]) -> None:
    path = out / MANIFEST_FILE
    if path.is_file():
        recorded = json.loads(path.read_text())
        if recorded != inputs:
            changed = sorted(k for k in inputs if recorded.get(k) != inputs[k])
            raise ConfigError(f"{out} holds a power analysis with other inputs ({', '.join(changed)}); use another "
                              "--out or the same options")
    else:
        atomic_write_text(path, json.dumps(inputs, indent=2) + "\n")


def _replicate(args: PowerArgs, manual: Path, folder: Path, ids: Sequence[str], a_logs: dict[str, Any]) -> dict:
    """One simulated study of the design: personalize the drivers ``ids`` on A, validate on B
    (no session-B refit: power counts the endpoints of the logs)."""
    verdict_path = folder / "validation" / VERDICT_FILE
    if not verdict_path.is_file():
        files = [a_logs[i] for i in ids]
        provenance = fitted_provenance(files, session_folder(manual, 0))  # hwp personalize's block
        result = personalize((f.load() for f in files), PersonalizationConfig(random_state=args.seed))
        save_profiles(result.profiles, folder / "profiles.json", provenance=provenance)
        run_heldout_validation(folder / "validation", result.profiles, session_folder(manual, 1), seed=args.seed,
                               progress=False, floor=False, comparators=args.comparators, retest=False)
    return json.loads(verdict_path.read_text())


def _replicate_job(job: tuple) -> dict:
    return _replicate(*job)


def run_power(args: PowerArgs) -> pd.DataFrame:
    """Simulate every design's replicate studies and count their verdicts (resumable).

    Returns:
        :func:`power_table` of the replicates (also written to ``out/power.csv``).

    Raises:
        ConfigError: bad inputs, or ``out`` holds a power analysis with other inputs.
    """
    kind = _check(args)
    designs = sorted(args.participants)
    largest = designs[-1]
    inputs = _inputs(args, kind)
    check_output(args.out, kind="folder", resumable=[OwnManifest(MANIFEST_FILE, POWER_SCHEMA)])
    with output_lock(args.out) as out:
        _check_manifest(out, inputs)
        manual = out / "manual"
        run_manual_experiment(manual, f"{kind}:{largest * args.replicates}", args.seed, human_model=args.human_model,
                              sessions=2, options=args.options, progress=args.progress, noise=args.noise,
                              same_script=args.same_script, scenario_configs=args.scenario_configs)
        a_logs = {d.driver_id: d for d in find_driver_logs(session_folder(manual, 0))}
        studies = [(n, r) for n in designs for r in range(args.replicates)]
        jobs = [(args, manual, out / "designs" / f"n{n}" / f"replicate-{r}", [str(r * largest + i) for i in range(n)],
                 a_logs) for n, r in studies]
        # The studies are independent: one per worker process (each is a personalization
        # and a small validation; their drives are already on disk).
        workers = max(1, min(args.options.workers, len(jobs)))
        if workers > 1:
            with concurrent.futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
                docs = list(pool.map(_replicate_job, jobs))
        else:
            docs = [_replicate_job(job) for job in jobs]
        rows = []
        for (n, r), doc in zip(studies, docs):
            for comparator, endpoints in doc["verdicts"].items():
                for endpoint, entry in endpoints.items():
                    if entry.get("n", 0) == 0 and endpoint in ("alpha_error", "tau_error_s"):
                        continue  # the parameter endpoints need a session-B fit, which power does not make
                    rows.append({"participants": n, "replicate": r, "comparator": comparator, "endpoint": endpoint,
                                 **{k: entry.get(k) for k in ("verdict", "n", "estimate", "ci_low", "ci_high", "p")}})
        if args.progress:
            print(f"hwp power: {len(studies)} studies done", file=sys.stderr, flush=True)
        replicates = pd.DataFrame(rows)
        table = power_table(replicates)
        atomic_write_text(out / REPLICATES_FILE, replicates.to_csv(index=False, float_format="%.6g"))
        atomic_write_text(out / POWER_FILE, table.to_csv(index=False, float_format="%.6g"))
        # matplotlib only when the figure is drawn
        from experiments.analysis.figures import plot_power
        plot_power(table, out / "power.png", HEADLINE_COMPARATOR if HEADLINE_COMPARATOR in args.comparators
                   else args.comparators[0],
                   title=f"{kind} drivers, {args.human_model}, noise {args.noise}, {args.replicates} replicates")
    return table


def power_table(replicates: pd.DataFrame) -> pd.DataFrame:
    """Per design, comparator and endpoint: the replicates and the share of each verdict.

    The share of ``helps`` is the power to detect a benefit; that of ``equivalent`` the
    power to rule out one larger than the smallest effect.
    """
    keys = ["participants", "comparator", "endpoint"]
    counts = replicates.groupby(keys)["verdict"].value_counts().unstack(fill_value=0)
    counts = counts.reindex(columns=list(VERDICTS), fill_value=0)
    total = counts.sum(axis=1)
    table = (counts.div(total, axis=0).add_prefix("share_")).reset_index()
    table.insert(3, "replicates", total.to_numpy())
    median = replicates.groupby(keys)["estimate"].median().rename("median_estimate").reset_index()
    table = table.merge(median, on=keys, how="left")
    order = {e: k for k, e in enumerate(ENDPOINTS)}
    return table.sort_values(["comparator", "endpoint", "participants"],
                             key=lambda c: c.map(order) if c.name == "endpoint" else c).reset_index(drop=True)


def _participants(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} must be comma-separated integers, e.g. 8,16,32") from None


def _main(args: argparse.Namespace) -> int:
    comparators = tuple(c.strip() for c in args.comparators.split(",")) if args.comparators else (HEADLINE_COMPARATOR,)
    table = run_power(PowerArgs(population=args.population, out=args.out, participants=args.participants,
                                replicates=args.replicates, seed=args.seed, human_model=args.human_model,
                                noise=args.noise, same_script=args.same_script, comparators=comparators,
                                options=runner_options(args), progress=not args.no_progress))
    headline = table[(table["comparator"] == comparators[0]) & (table["endpoint"] == ENDPOINTS[0])]
    for r in headline.itertuples():
        print(f"hwp power: {r.participants:>4} participants: helps {r.share_helps:.0%}, equivalent "
              f"{r.share_equivalent:.0%}, harms {r.share_harms:.0%}, inconclusive {r.share_inconclusive:.0%} "
              f"({r.replicates} studies; P vs {comparators[0]}, {ENDPOINTS[0]})")
    print(f"hwp power: written to {Path(args.out) / POWER_FILE} and power.png")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "power", help="simulate whole held-out studies per number of participants: how many does the claim need?",
        description="For every design (--participants) simulate --replicates held-out studies (manual sessions A "
                    "and B, personalization on A, validation on B) and write the share of each verdict per "
                    "endpoint (power.csv, power.png). Resumable. docs/validation.md.")
    parser.add_argument("--population", required=True, help=f"the kind of drivers: {', '.join(POWER_KINDS)}")
    parser.add_argument("--human-model", default="eq5", choices=POPULATION_MODELS, help="the drivers' lateral model")
    parser.add_argument("--noise", default="literature", choices=NOISE_LEVELS,
                        help="the drivers' noise: literature (default) or low (the reduced sizes)")
    parser.add_argument("--participants", type=_participants, default=(8, 16, 32, 64, 128), metavar="N,N,...",
                        help="the designs (default 8,16,32,64,128)")
    parser.add_argument("--replicates", type=integer(1), default=20, metavar="R",
                        help="simulated studies per design (default 20)")
    parser.add_argument("--comparators", default=None, metavar="NAME,...",
                        help=f"pilots validated beside P (default {HEADLINE_COMPARATOR}; any of "
                             f"{', '.join(COMPARATORS[1:])})")
    parser.add_argument("--same-script", action="store_true", help="session B on session A's leader script")
    add_seed_option(parser)
    parser.add_argument("--out", required=True, help="output folder")
    add_runner_options(parser)
    parser.add_argument("--no-progress", action="store_true")
    parser.set_defaults(func=_main)
