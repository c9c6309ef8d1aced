"""The experiment spec of `ka reproduce`: a TOML file in, a validated grid of runs out (pure).

    spec = load_spec("experiments/paper.toml")
    runs = plan_runs(spec, out="runs/paper", only=["slide"], seeds=[0])

A spec has `[defaults]` (keys every experiment takes unless it sets them), optional
`[groups.NAME]` (keys over the defaults for the experiments that set `group = "NAME"`), named predictor
recipes `[predictors.NAME]`, named dataset recipes `[datasets.NAME]` (what an offline experiment
trains from: collected once, annotated once per method) and `[experiments.NAME]`, and optionally
`records`: a folder (relative to the spec) of exported results (`runs/<experiment>/<method>-s<seed>`,
`predictors/<hash>`, as `scripts/grid.sh export` writes them), whose finished runs count as done. Every key is checked
before anything runs; a bad one is a `SpecError` naming the file, the table and the key.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import re
import tomllib
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from kaoffline.errors import KaError
from kaoffline.rl.config import CA_STRATEGIES, PolicyTrainConfig, TrainError
from kaoffline.rl.objectives import misplaced_option, objective_options
from kaoffline.settings import check_fields, flag_of


class SpecError(KaError, ValueError):
    """A bad `ka reproduce` spec or selection: one line naming the file and the key."""


EXPERIMENT_KEYS = (
    "env",
    "zone",
    "workers",
    "her",
    "methods",
    "distribution_length",
    "offset_length",
    "min_nominations",
    "epochs",
    "seeds",
    "eval_episodes",
)
# compare_with: another experiment whose runs the report sets beside this one's (same method and seed)
# dataset: the [datasets.*] recipe an offline experiment (mode = "offline") trains from
OPTIONAL_KEYS = {
    "predictor": None,
    "dataset": None,
    "priority": 0,
    "paper": {},
    "trial_cpus": None,
    "compare_with": None,
}
# the settings of an offline objective (the offline table names them beside the objective)
OBJECTIVE_KEYS = tuple(objective_options())  # the objective registry's own settings (the critic's included)
# the training settings a spec may change (tests use them for tiny runs); the rest are the paper's
TRAINING_KEYS = (
    "cycles",
    "batches",
    "batch_size",
    "test_episodes",
    "episodes_per_worker",
    "precision",
    "learner_threads",
    "mode",
    "objective",
    *OBJECTIVE_KEYS,
)
# the keys of [defaults], of a [groups.NAME] and of an experiment (which may also name its `group`)
SETTING_KEYS = (*EXPERIMENT_KEYS, *OPTIONAL_KEYS, *TRAINING_KEYS)
DATASET_KEYS = {"policy": None, "episodes": None, "seed": None, "noise_std": 0.0, "random_eps": 0.0, "zone": "all"}
PREDICTOR_TRAIN_KEYS = {"epochs": None, "lr": None, "seed": None, "batch_size": 128, "horizon": 50}
# keys an experiment may change between invocations on one --out: they add, drop or extend runs
# without changing any run that exists (epochs: a run continues to the new count)
FREE_KEYS = ("methods", "seeds", "epochs", "priority", "paper", "trial_cpus", "compare_with")
RESERVED_NAMES = ("predictors", "datasets", "report", "ray")
# spec key -> the PolicyTrainConfig field whose declared bounds or choices check its value (or each of its list's)
SETTING_FIELDS = {
    "workers": "workers",
    "her": "her",
    "methods": "ca",
    "distribution_length": "distribution_length",
    "offset_length": "offset_length",
    "min_nominations": "min_nominations",
    "epochs": "epochs",
    "seeds": "seed",
    **{k: k for k in TRAINING_KEYS},
}
# the PolicyTrainConfig fields every run's spec decides
RUN_FIELDS = (
    "env_id",
    "zone",
    "ca",
    "her",
    "workers",
    "seed",
    "datasets",
    "predictor",
    "distribution_length",
    "offset_length",
    "min_nominations",
)
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")


@dataclass
class Run:
    """One training run of the grid: `--out/<experiment>/<method>-s<seed>`."""

    experiment: str
    method: str
    seed: int
    dir: str  # absolute: Ray workers run in other folders (and, on a cluster, machines)
    train: dict  # PolicyTrainConfig keyword arguments
    env: str
    zone: str
    workers: int
    epochs: int
    eval_episodes: int
    trial_cpus: int | None  # CPUs a trial asks for; None: min(workers, cores)
    predictor_key: str | None  # the predictor this run needs (`--out/predictors/<key>`), if any
    spec_keys: list[str]  # the PolicyTrainConfig fields the spec decides (the rest: the trainer's defaults)
    record: str | None = None  # where its exported record would be (`records`/runs/...), if the spec names records
    # an offline run's dataset: {"key", "name", "recipe", "policy" (resolved), "raw": the collected folder,
    # "annotation": None (method none) or {"dir", "strategy", "predictor_key", credit settings}}
    dataset: dict | None = None

    @property
    def id(self) -> str:
        return f"{self.experiment}/{self.method}-s{self.seed}"


# -- checks -------------------------------------------------------------------------------------
def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class _Where:
    """Names the file and the table in every message."""

    def __init__(self, path: str, table: str):
        self.prefix = f"{path}: [{table}]"

    def fail(self, key: str, message: str):
        raise SpecError(f"{self.prefix}{' ' + key if key else ''}: {message}")

    def pos_int(self, key: str, v, zero_ok: bool = False) -> int:
        if not _is_int(v) or v < (0 if zero_ok else 1):
            self.fail(key, f"{v!r}: expected a {'non-negative' if zero_ok else 'positive'} whole number")
        return v

    def choice(self, key: str, v, options, what: str) -> str:
        if v not in options:
            self.fail(key, f"unknown {what} {v!r}, expected one of {', '.join(options)}")
        return v

    def setting(self, key: str, v):
        """A PolicyTrainConfig setting, by its field's declared bounds and choices (kaoffline.settings)."""
        name = SETTING_FIELDS[key]
        try:
            check_fields(PolicyTrainConfig(env_id="", out="", **{name: v}), TrainError)
        except TrainError as e:  # "--flag value: expected ...": the key stands for the flag
            self.fail(key, str(e).removeprefix(f"{flag_of(_FIELDS[name])} "))
        return v

    def env_zone(self, env, zone) -> None:
        from kaoffline.envs import check_env_zone

        try:
            check_env_zone(env, zone, TrainError)
        except TrainError as e:
            key = "env" if str(e).startswith("--env ") else "zone"
            self.fail(key, str(e).removeprefix(f"--{key} "))

    def known_keys(self, table: dict, allowed, prefix: str = "") -> None:
        for k in table:
            if k not in allowed:
                self.fail(prefix + k, f"unknown key, expected one of {', '.join(allowed)}")


_FIELDS = {f.name: f for f in fields(PolicyTrainConfig)}


def _table(where: _Where, key: str, v) -> dict:
    if not isinstance(v, dict):
        where.fail(key, f"expected a table, got {type(v).__name__}")
    return v


def is_builtin_policy(policy: str) -> bool:
    return policy == "random" or policy.startswith("scripted")


def _check_dataset(where: _Where, key: str, d, trained_ok: bool = False) -> dict:
    """A collection recipe; `trained_ok`: its policy may also be a trained policy's folder (a zoo
    policy), relative to the spec."""
    from kaoffline.envs import ZONES

    d = _table(where, key, d)
    pre = f"{key}." if key else ""
    where.known_keys(d, DATASET_KEYS, prefix=pre)
    out = {k: d.get(k, default) for k, default in DATASET_KEYS.items()}
    for k in ("policy", "episodes", "seed"):
        if k not in d:
            where.fail(f"{pre}{k}", "missing")
    if not isinstance(out["policy"], str) or not (trained_ok or is_builtin_policy(out["policy"])):
        where.fail(
            f"{pre}policy",
            f"{out['policy']!r}: expected random or a scripted expert "
            "(scripted, scripted-strike, scripted-random-strike)"
            + (", or a trained policy's folder relative to the spec (policies/NAME)" if trained_ok else ""),
        )
    where.pos_int(f"{pre}episodes", out["episodes"])
    where.pos_int(f"{pre}seed", out["seed"], zero_ok=True)
    for k in ("noise_std", "random_eps"):
        if not _is_number(out[k]) or out[k] < 0:
            where.fail(f"{pre}{k}", f"{out[k]!r}: expected a non-negative number")
        out[k] = float(out[k])
    where.choice(f"{pre}zone", out["zone"], ZONES, "zone")
    return out


def _check_recipe(path: str, name: str, recipe) -> dict:
    where = _Where(path, f"predictors.{name}")
    recipe = _table(where, "", recipe)
    where.known_keys(recipe, ("datasets", "train"))
    for k in ("datasets", "train"):
        if k not in recipe:
            where.fail(k, "missing")
    if not isinstance(recipe["datasets"], list) or not recipe["datasets"]:
        where.fail("datasets", "expected a non-empty list of {policy, episodes, seed, ...} tables")
    datasets = [_check_dataset(where, f"datasets[{i}]", d) for i, d in enumerate(recipe["datasets"])]
    t = _table(where, "train", recipe["train"])
    where.known_keys(t, PREDICTOR_TRAIN_KEYS, prefix="train.")
    train = {k: t.get(k, default) for k, default in PREDICTOR_TRAIN_KEYS.items()}
    for k in ("epochs", "lr", "seed"):
        if k not in t:
            where.fail(f"train.{k}", "missing")
    for k in ("epochs", "batch_size", "horizon"):
        where.pos_int(f"train.{k}", train[k])
    where.pos_int("train.seed", train["seed"], zero_ok=True)
    if not _is_number(train["lr"]) or train["lr"] <= 0:
        where.fail("train.lr", f"{train['lr']!r}: expected a positive number")
    train["lr"] = float(train["lr"])
    return {"datasets": datasets, "train": train}


def _hash(value: dict) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


def predictor_key(recipe: dict, env: str) -> str:
    """The folder name of a predictor: the hash of what it is built from (recipe + env), so every
    experiment with the same recipe shares one, and a changed recipe never reuses an old one."""
    return _hash({"env": env, "datasets": recipe["datasets"], "train": recipe["train"]})


def dataset_key(recipe: dict, env: str) -> str:
    """The folder name of an offline experiment's dataset: the hash of its collection recipe + env."""
    return _hash({"env": env, **recipe})


def annotation_key(dataset: str, method: str, predictor: str, credit: dict) -> str:
    """The folder name of one annotated copy of a dataset: the dataset's key, and the hash of the
    strategy, the predictor and the credit settings the annotation depends on."""
    return f"{dataset}-{method}-{_hash({'predictor': predictor, **credit})}"


def _check_collectable(path: str, table: str, ds: dict, env: str, experiment: str, spec_dir: Path) -> None:
    """A collection recipe can run for `env`: its scripted expert exists there, its policy folder exists."""
    from kaoffline.collect.collector import CollectConfig, CollectError

    policy = ds["policy"] if is_builtin_policy(ds["policy"]) else str(spec_dir / ds["policy"])
    if not is_builtin_policy(policy) and not Path(policy).exists():
        raise SpecError(
            f"{path}: [{table}] policy: {ds['policy']!r}: no such policy folder ({policy}); expected random, "
            "a scripted expert or a trained policy's folder relative to the spec (policies/NAME)"
        )
    try:
        CollectConfig(
            env_id=env,
            out="",
            episodes=ds["episodes"],
            policy=policy,
            zone=ds["zone"],
            seed=ds["seed"],
            noise_std=ds["noise_std"],
            random_eps=ds["random_eps"],
        ).validate()
    except CollectError as err:
        raise SpecError(f"{path}: [{table}] (for [{experiment}], {env}): {str(err).removeprefix('--')}") from None


def _check_offline(path: str, name: str, where: _Where, exp: dict, e: dict, datasets: dict, spec_dir: Path):
    """An offline experiment names the [datasets.*] recipe it trains from; an online one none."""
    dname = exp.get("dataset")
    offline = e["training"].get("mode", "online") == "offline"
    if dname is None:
        if offline:
            where.fail(
                "dataset", 'missing: mode = "offline" trains from a dataset; name one of the [datasets.*] recipes'
            )
        return None
    if not offline:
        where.fail("dataset", f'{dname!r}: only an offline experiment trains from a dataset (set mode = "offline")')
    if dname not in datasets:
        where.fail("dataset", f"unknown dataset {dname!r}, expected one of {', '.join(datasets) or '(none defined)'}")
    recipe = datasets[dname]
    _check_collectable(path, f"datasets.{dname}", recipe, e["env"], name, spec_dir)
    return {"name": dname, "key": dataset_key(recipe, e["env"]), **copy.deepcopy(recipe)}


def _check_experiment(  # noqa: C901 (each key of an experiment table, checked in order)
    path: str, name: str, exp: dict, recipes: dict, datasets: dict | None = None, spec_dir: Path = Path(".")
) -> dict:
    where = _Where(path, name)
    if not NAME.match(name) or name in RESERVED_NAMES:
        raise SpecError(
            f"{path}: [experiments.{name}]: the name must be letters, digits, - and _ "
            f"(it names a folder), and none of {', '.join(RESERVED_NAMES)}"
        )
    where.known_keys(exp, (*SETTING_KEYS, "group"))  # group: popped by parse_spec, listed for the message
    for k in EXPERIMENT_KEYS:
        if k not in exp:
            where.fail(k, "missing (set it here, in its [groups.NAME] or in [defaults])")
    datasets = datasets or {}
    e = {k: exp[k] for k in EXPERIMENT_KEYS}
    where.env_zone(e["env"], e["zone"])
    where.setting("workers", e["workers"])
    where.setting("her", e["her"])
    if not isinstance(e["methods"], list) or not e["methods"]:
        where.fail("methods", f"expected a non-empty list of {', '.join(CA_STRATEGIES)}")
    for m in e["methods"]:
        where.setting("methods", m)
    if len(set(e["methods"])) != len(e["methods"]):
        where.fail("methods", "a method is listed twice")
    where.setting("distribution_length", e["distribution_length"])
    where.setting("offset_length", None if e["offset_length"] == "auto" else e["offset_length"])
    where.setting("min_nominations", e["min_nominations"])
    where.setting("epochs", e["epochs"])
    if not isinstance(e["seeds"], list) or not e["seeds"]:
        where.fail("seeds", "expected a non-empty list of whole numbers")
    for s in e["seeds"]:
        where.setting("seeds", s)
    if len(set(e["seeds"])) != len(e["seeds"]):
        where.fail("seeds", "a seed is listed twice")
    where.pos_int("eval_episodes", e["eval_episodes"])
    priority = exp.get("priority", 0)
    if not _is_int(priority):
        where.fail("priority", f"{priority!r}: expected a whole number (lower runs first)")
    e["priority"] = priority
    # the CPUs a trial asks Ray for (its rollout processes); None: min(workers, the node's cores)
    trial_cpus = exp.get("trial_cpus")
    if trial_cpus is not None:
        where.pos_int("trial_cpus", trial_cpus)
    e["trial_cpus"] = trial_cpus

    # only what the spec sets: the rest follows the trainer's defaults (its resume check guards them)
    training = {k: exp[k] for k in TRAINING_KEYS if k in exp}
    for k, v in training.items():
        where.setting(k, v)
    # 0 (one per rollout process) is leaving it out: config.json records the count it resolved to
    if "learner_threads" in training:
        where.pos_int("learner_threads", training["learner_threads"])
    chosen = training.get("objective", _FIELDS["objective"].default)
    misplaced = misplaced_option(chosen, training, {k: f.default for k, f in _FIELDS.items()})
    if misplaced:
        k, readers = misplaced
        where.fail(k, f"{training[k]!r}: only objective {' or '.join(readers)} reads it, and this one's is {chosen}")
    e["training"] = training

    pname = exp.get("predictor")
    if pname is None:
        if any(m != "none" for m in e["methods"]):
            where.fail(
                "predictor",
                f"missing: the methods {', '.join(m for m in e['methods'] if m != 'none')} "
                "credit with a predictor; name one of the [predictors.*] recipes",
            )
        e["predictor"] = None
    else:
        if pname not in recipes:
            where.fail(
                "predictor", f"unknown predictor {pname!r}, expected one of {', '.join(recipes) or '(none defined)'}"
            )
        recipe = recipes[pname]
        # the recipe's scripted experts must exist for this env: refuse now, not minutes into a build
        for i, ds in enumerate(recipe["datasets"]):
            _check_collectable(path, f"predictors.{pname}] datasets[{i}", ds, e["env"], name, spec_dir)
        e["predictor"] = {"name": pname, "key": predictor_key(recipe, e["env"]), **copy.deepcopy(recipe)}

    e["dataset"] = _check_offline(path, name, where, exp, e, datasets, spec_dir)

    compare = exp.get("compare_with")
    if compare is not None and (not isinstance(compare, str) or compare == name):
        where.fail("compare_with", f"{compare!r}: expected the name of another experiment")
    e["compare_with"] = compare

    paper = _table(where, "paper", exp.get("paper", {}))
    for m, v in paper.items():
        where.choice(f"paper.{m}", m, CA_STRATEGIES, "method")
        if not (isinstance(v, list) and len(v) == 2 and all(_is_number(x) for x in v)):
            where.fail(f"paper.{m}", f"{v!r}: expected [mean, std] in percent")
    e["paper"] = {m: [float(v[0]), float(v[1])] for m, v in paper.items()}
    return e


def parse_spec(text: str, path: str) -> dict:
    """TOML text -> the resolved spec: {"experiments": {name: every key filled in}}."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{path}: not valid TOML: {e}") from None
    top = _Where(path, "top level")
    top.known_keys(raw, ("defaults", "groups", "predictors", "datasets", "experiments", "records"))
    records = raw.get("records")
    if records is not None and (not isinstance(records, str) or not records):
        top.fail("records", f'{records!r}: expected a folder, relative to the spec (e.g. "../results/paper")')
    defaults = _settings(_Where(path, "defaults"), raw.get("defaults", {}))
    groups = {
        name: _settings(_Where(path, f"groups.{name}"), group)
        for name, group in _table(top, "groups", raw.get("groups", {})).items()
    }
    recipes = {
        name: _check_recipe(path, name, r)
        for name, r in _table(_Where(path, "predictors"), "", raw.get("predictors", {})).items()
    }
    datasets = {
        name: _check_dataset(_Where(path, f"datasets.{name}"), "", d, trained_ok=True)
        for name, d in _table(_Where(path, "datasets"), "", raw.get("datasets", {})).items()
    }
    spec_dir = Path(os.path.abspath(Path(path).parent))
    experiments = _table(_Where(path, "experiments"), "", raw.get("experiments", {}))
    if not experiments:
        raise SpecError(f"{path}: [experiments]: missing (expected at least one [experiments.NAME] table)")
    resolved = {}
    for name, exp in experiments.items():
        exp = dict(_table(_Where(path, name), "", exp))
        group = _group(_Where(path, name), exp.pop("group", None), groups)
        exp = {**copy.deepcopy(defaults), **copy.deepcopy(group), **exp}
        resolved[name] = _check_experiment(path, name, exp, recipes, datasets, spec_dir)
    for name, e in resolved.items():
        _check_compare(path, name, e, resolved)
    # dir: where a dataset recipe's policy folder is found (not recorded in spec.json: a path of this machine)
    spec = {"experiments": resolved, "dir": str(spec_dir)}
    if records is not None:
        spec["records"] = os.path.abspath(Path(path).parent / records)
        if Path(spec["records"]).exists() and not Path(spec["records"]).is_dir():
            top.fail(
                "records", f"{spec['records']} is not a folder (expected the folder `scripts/grid.sh export` writes)"
            )
    return spec


def _settings(where: _Where, table) -> dict:
    """[defaults] or a [groups.NAME]: a table of experiment keys."""
    where.known_keys(_table(where, "", table), SETTING_KEYS)
    return table


def _group(where: _Where, name, groups: dict) -> dict:
    """The [groups.NAME] an experiment's `group` names: keys it takes over [defaults], under its own."""
    if name is None:
        return {}
    if not groups:
        where.fail("group", f"{name!r}: the spec has no [groups.NAME] tables")
    return groups[where.choice("group", name, list(groups), "group")]


def _check_compare(path: str, name: str, e: dict, experiments: dict) -> None:
    """compare_with names an experiment evaluated on the same goals, with a method in common:
    the report pairs their runs goal by goal."""
    other = e["compare_with"]
    if other is None:
        return
    where = _Where(path, name)
    if other not in experiments:
        where.fail(
            "compare_with", f"no experiment {other!r}, expected one of {', '.join(n for n in experiments if n != name)}"
        )
    for k in ("env", "zone", "eval_episodes"):
        if experiments[other][k] != e[k]:
            where.fail(
                "compare_with",
                f"[{other}] has {k} {experiments[other][k]!r}, this one {e[k]!r}: expected the "
                "same goals (env, zone, eval_episodes) to compare runs",
            )
    if not set(e["methods"]) & set(experiments[other]["methods"]):
        where.fail("compare_with", f"no method in common with [{other}] ({', '.join(experiments[other]['methods'])})")


def load_spec(path: str | Path) -> dict:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise SpecError(f"{path}: cannot read the spec ({e.strerror or e})") from None
    return parse_spec(text, str(path))


# -- the run list -------------------------------------------------------------------------------
def parse_list(option: str, text: str | None, cast=str) -> list | None:
    """`--only slide,slide-far` / `--seeds 0,1` -> a list (None: not given)."""
    if text is None:
        return None
    items = [t.strip() for t in text.split(",") if t.strip()]
    try:
        values = [cast(t) for t in items]
    except ValueError:
        raise SpecError(
            f"{option} {text}: expected a comma-separated list of {'whole numbers' if cast is int else 'names'}"
        ) from None
    if not values:
        raise SpecError(f"{option} {text!r}: empty")
    return values


def select(spec: dict, path: str, only: list[str] | None, seeds: list[int] | None, epochs: int | None) -> dict:
    """The spec cut down to `--only` experiments and `--seeds`, with `--epochs` applied."""
    experiments = spec["experiments"]
    for name in only or []:
        if name not in experiments:
            raise SpecError(f"--only {name}: no such experiment in {path}, expected one of {', '.join(experiments)}")
    if epochs is not None and (not _is_int(epochs) or epochs <= 0):
        raise SpecError(f"--epochs {epochs}: expected a positive whole number")
    chosen = {}
    for name, e in experiments.items():
        if only is not None and name not in only:
            continue
        e = copy.deepcopy(e)
        if seeds is not None:
            e["seeds"] = [s for s in e["seeds"] if s in seeds]
        if epochs is not None:
            e["epochs"] = epochs
        if e["seeds"]:
            chosen[name] = e
    for s in seeds or []:
        if not any(s in e["seeds"] for e in chosen.values()):
            raise SpecError(f"--seeds {s}: no selected experiment has seed {s} in {path}")
    return {**spec, "experiments": chosen}


def plan_runs(spec: dict, out: str | Path) -> list[Run]:
    """Every run of the spec, in the order they should start: by priority, then seed (seed 0 of
    every experiment before seed 1 of any), then the file's order of experiments and methods.
    Each run's PolicyTrainConfig is validated here."""
    out = Path(os.path.abspath(out))
    records = spec.get("records")
    runs = []
    for name, e in spec["experiments"].items():
        for method in e["methods"]:
            for seed in e["seeds"]:
                run_dir = out / name / f"{method}-s{seed}"
                key = e["predictor"]["key"] if e["predictor"] and method != "none" else None
                data = _run_dataset(spec, out, e, method, key)
                cfg = PolicyTrainConfig(
                    env_id=e["env"],
                    out=str(run_dir),
                    zone=e["zone"],
                    ca=method,
                    her=e["her"],
                    epochs=e["epochs"],
                    workers=e["workers"],
                    seed=seed,
                    predictor=str(predictor_dir(out, key)) if key else None,
                    distribution_length=e["distribution_length"],
                    offset_length=None if e["offset_length"] == "auto" else e["offset_length"],
                    min_nominations=e["min_nominations"],
                    datasets=[data["annotation"]["dir"] if data["annotation"] else data["raw"]] if data else [],
                    **e["training"],
                )
                try:
                    cfg.validate()
                except TrainError as err:
                    raise SpecError(f"[{name}] {method} seed {seed}: {err}") from None
                decided = [*RUN_FIELDS, *(k for k, v in e["training"].items() if (k, v) != ("precision", "auto"))]
                runs.append(
                    Run(
                        experiment=name,
                        method=method,
                        seed=seed,
                        dir=str(run_dir),
                        train=asdict(cfg),
                        env=e["env"],
                        zone=e["zone"],
                        workers=e["workers"],
                        epochs=e["epochs"],
                        eval_episodes=e["eval_episodes"],
                        trial_cpus=e.get("trial_cpus"),
                        predictor_key=key,
                        spec_keys=decided,
                        record=str(Path(records) / "runs" / name / f"{method}-s{seed}") if records else None,
                        dataset=data,
                    )
                )
    order = {name: i for i, name in enumerate(spec["experiments"])}
    return sorted(
        runs,
        key=lambda r: (
            spec["experiments"][r.experiment]["priority"],
            r.seed,
            order[r.experiment],
            spec["experiments"][r.experiment]["methods"].index(r.method),
        ),
    )


def _run_dataset(spec: dict, out: Path, e: dict, method: str, predictor: str | None) -> dict | None:
    """Where an offline run's dataset is (`--out/datasets/<key>/<key>`, collected once) and, for a
    credit method, its annotated copy (`--out/datasets/<key>/<annotation key>`, once per method,
    predictor and credit settings)."""
    d = e.get("dataset")
    if not d:
        return None
    recipe = {k: d[k] for k in DATASET_KEYS}
    policy = (
        recipe["policy"] if is_builtin_policy(recipe["policy"]) else str(Path(spec.get("dir", ".")) / recipe["policy"])
    )
    root = dataset_root(out, d["key"])
    annotation = None
    if method != "none":
        credit = {k: e[k] for k in ("distribution_length", "offset_length", "min_nominations")}
        credit["offset_length"] = None if credit["offset_length"] == "auto" else credit["offset_length"]
        name = annotation_key(d["key"], method, predictor, credit)
        annotation = {"dir": str(root / name), "strategy": method, "predictor_key": predictor, **credit}
    return {
        "key": d["key"],
        "name": d["name"],
        "recipe": recipe,
        "policy": os.path.normpath(policy),
        "raw": str(root / d["key"]),
        "annotation": annotation,
    }


def dataset_root(out: str | Path, key: str) -> Path:
    return Path(os.path.abspath(out)) / "datasets" / key


def predictor_root(out: str | Path, key: str) -> Path:
    return Path(os.path.abspath(out)) / "predictors" / key


def predictor_dir(out: str | Path, key: str) -> Path:
    return predictor_root(out, key) / "predictor"


# -- one --out, one grid ------------------------------------------------------------------------
def _first_difference(a, b, where: str = "") -> tuple[str, object, object] | None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in list(a) + [k for k in b if k not in a]:
            if k in ("name", "key") and where == "predictor":
                continue  # a label and a hash: the recipe's content is compared below, key by key
            d = _first_difference(a.get(k), b.get(k), f"{where}.{k}" if where else k)
            if d:
                return d
        return None
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            d = _first_difference(x, y, f"{where}[{i}]")
            if d:
                return d
        return None
    return None if a == b else (where, a, b)


def check_same_grid(stored: dict, spec: dict, stored_path: str, spec_path: str) -> None:
    """Refuse a spec that changes a run an --out already holds: every key of an experiment in both
    must match, except those that only add, drop or extend runs (FREE_KEYS)."""
    for name, e in spec["experiments"].items():
        old = stored.get("experiments", {}).get(name)
        if old is None:
            continue
        a = {k: v for k, v in old.items() if k not in FREE_KEYS}
        b = {k: v for k, v in e.items() if k not in FREE_KEYS}
        # pinning a precision left to `auto` before is allowed: each run already there is checked
        # against its own config.json (which records what auto resolved to) before anything runs
        if a.get("training", {}).get("precision", "auto") == "auto" and "precision" in b.get("training", {}):
            a = {**a, "training": {**a.get("training", {}), "precision": b["training"]["precision"]}}
        d = _first_difference(a, b)
        if d:
            key, was, now = d
            raise SpecError(
                f"{stored_path}: [{name}] {key} is {json.dumps(was)} there, {json.dumps(now)} in {spec_path}: "
                f"this --out holds runs of the other setting; choose another --out"
            )


def recorded_grid(stored: dict | None, spec: dict, selected: dict, epochs_given: bool) -> dict:
    """What --out/spec.json records after this invocation. Experiments of earlier invocations that
    this spec leaves out stay (a later spec that brings one back is still checked against what is
    on disk). `epochs` is the target last asked of an experiment's runs: --epochs for the
    selected ones, else the spec's; an experiment left out by --only keeps its recorded target."""
    before = (stored or {}).get("experiments", {})
    experiments = copy.deepcopy(before)
    for name, e in spec["experiments"].items():
        e = copy.deepcopy(e)
        if name in selected["experiments"] and epochs_given:
            e["epochs"] = selected["experiments"][name]["epochs"]
        elif name not in selected["experiments"] and name in before:
            e["epochs"] = before[name]["epochs"]
        experiments[name] = e
    return {"experiments": experiments}
