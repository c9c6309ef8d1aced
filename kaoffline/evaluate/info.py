"""`ka info PATH`: a readable summary of a kaoffline dataset, run directory, predictor or eval output."""

from __future__ import annotations

from pathlib import Path

from kaoffline.data.schema import DataError


def kind_of(path: Path) -> str:
    path = Path(path)
    if (path / "meta/info.json").is_file() and ((path / "meta/kaoffline.json").is_file() or _carries(path)):
        return "dataset"
    if path.is_dir() and any(path.glob("episodes-*.mcap")) or path.suffix == ".mcap":
        return "mcap"
    if (path / "progress.csv").is_file() or (path / "checkpoints").is_dir():
        return "run"
    if (path / "eval.json").is_file():
        return "eval"
    if (path / "model.safetensors").is_file() and (path / "config.json").is_file():
        return "predictor"
    if (path / "meta/info.json").is_file():
        from kaoffline.data.provenance import not_ours

        raise not_ours(path)
    raise DataError(f"{path}: not a kaoffline dataset, MCAP recording, run directory, predictor or eval output")


def _carries(path: Path) -> bool:
    """A LeRobot tool's output of a kaoffline dataset: its info.json carries our provenance."""
    from kaoffline.data.provenance import carried_block
    from kaoffline.data.reader import read_info

    return carried_block(read_info(path)) is not None


def describe(path: str | Path) -> str:
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such file or folder")
    return {"dataset": _dataset, "mcap": _mcap, "run": _run, "eval": _eval, "predictor": _predictor}[kind_of(path)](
        path
    )


def _dataset(path: Path) -> str:
    from kaoffline.data.card import dataset_card

    return dataset_card(path)


def _mcap(path: Path) -> str:
    from kaoffline.data.mcap_io import mcap_summary

    meta, n = mcap_summary(path)
    spec = meta.get("behaviour_policy", {}).get("spec")
    return f"{path}: MCAP recording of {n} episodes, env {meta.get('env_id')}, behaviour policy {spec}"


# config.json's fields `ka info` shows, where present
RUN_FIELDS = {
    "env_id": str,
    "zone": str,
    "ca": str,
    "her": str,
    "mode": str,
    "workers": int,
    "seed": int,
    "precision": str,
    "datasets": list,
    "predictor": (str, type(None)),
    "epochs": int,
}


def _run(path: Path) -> str:
    from kaoffline.data.validate import field, read_json
    from kaoffline.rl.progress import read_progress

    where = path / "config.json"
    started = (path / "progress.csv").exists() or any((path / "checkpoints" / n).exists() for n in ("best", "last"))
    if started or where.exists():
        cfg = read_json(where, dict, optional=RUN_FIELDS, missing="`ka train policy` writes it before the first epoch")
    else:
        cfg = {}
    for i, d in enumerate(cfg.get("datasets") or []):
        field({f"datasets.{i}": d}, f"datasets.{i}", str, where)
    lines = [
        f"{path}: `ka train policy` run directory",
        f"  env {cfg.get('env_id')} zone {cfg.get('zone')}  ca {cfg.get('ca')}  her {cfg.get('her')}  mode {cfg.get('mode')}  "
        f"workers {cfg.get('workers')}  seed {cfg.get('seed')}  precision {cfg.get('precision')}",
        f"  datasets: {', '.join(map(str, cfg.get('datasets') or [])) or 'none'}  predictor: {cfg.get('predictor') or 'none'}",
    ]
    lines += _cpus(path / "cpus.json", cfg.get("precision"))
    rows = read_progress(path / "progress.csv", missing_ok=True)
    if rows:
        best = max(rows, key=lambda r: r["test_success_rate"])
        last = rows[-1]
        lines += [
            f"  epochs done: {last['epoch']:.0f} of {cfg.get('epochs')}  env steps {last['env_steps']:.0f}  "
            f"wall {last['wall_time_s']:.0f} s",
            f"  last test success {last['test_success_rate']:.0%}  mean Q {last['mean_q']:.2f}  "
            f"best {best['test_success_rate']:.0%} (epoch {best['epoch']:.0f})",
        ]
    for name in ("best", "last"):
        if (path / "checkpoints" / name).is_dir():
            lines.append(f"  checkpoint {name}: {path / 'checkpoints' / name}")
    return "\n".join(lines)


def _cpus(where: Path, precision) -> list[str]:
    """The CPUs the run trained on (`cpus.json`, kaoffline.rl.train.record_cpu), or this machine's
    for a run that predates the file."""
    from kaoffline.cpu import describe
    from kaoffline.data.validate import field, read_json

    if not where.exists():
        return [f"  cpu: not recorded (a run older than cpus.json); here: {describe(precision)}"]
    lines = []
    for i, e in enumerate(read_json(where, list)):
        e = field({f"[{i}]": e}, f"[{i}]", dict, where)
        flags = field(e, "flags", dict, where)
        arith = f"precision {precision}" + (f" ({field(e, 'kernels', str, where)})" if precision == "bf16" else "")
        lines.append(
            f"  cpu from epoch {field(e, 'from_epoch', int, where)}: {field(e, 'cpu', str, where)}; "
            + ", ".join(f"{k} {'yes' if v else 'no'}" for k, v in flags.items())
            + f"; {arith}"
        )
    return lines


def _eval(path: Path) -> str:
    from kaoffline.data.validate import read_eval_summary

    e = read_eval_summary(path)
    lo, hi = e["ci95"]
    rate = f"{e['success_rate']:.1%} (95% CI {lo:.1%}-{hi:.1%})" if e["success_rate"] is not None else "none"
    lines = [
        f"{path}: `ka eval` of {e.get('policy')} on {e.get('env_id')} (zone {e.get('zone')})",
        f"  {e['n_episodes']} episodes: success {rate}",
    ]
    for z, v in e.get("zones", {}).items():
        if v["n_episodes"] and v.get("success_rate") is not None:
            lines.append(f"  {z}: {v['success_rate']:.1%} of {v['n_episodes']}")
    return "\n".join(lines)


def _predictor(path: Path) -> str:
    from kaoffline.data.validate import field, read_json

    where = path / "config.json"
    cfg = read_json(
        where,
        dict,
        optional={"env_id": str, "horizon": int, "layers": int, "hidden": int, "obs_dim": int, "source": dict},
    )
    lines = [
        f"{path}: rewards predictor for {cfg.get('env_id')} (p = {cfg.get('horizon')}, {cfg.get('layers')} x "
        f"{cfg.get('hidden')} tanh, obs {cfg.get('obs_dim')})"
    ]
    for i, d in enumerate(
        field(cfg.get("source", {}), "datasets", list, where, optional=True, default=[], name="source.datasets")
    ):
        name = f"source.datasets.{i}"
        entry = field({name: d}, name, dict, where)
        lines.append(
            f"  trained on {field(entry, 'path', str, where, name=name + '.path')} "
            f"({field(entry, 'episodes', int, where, name=name + '.episodes')} episodes)"
        )
    if (path / "metrics.json").exists():
        metrics = path / "metrics.json"
        m = field(read_json(metrics, dict), "held_out", dict, metrics, optional=True, default={})
        if m:
            brier = field(m, "brier", list, metrics, name="held_out.brier")
            auroc = field(m, "auroc", list, metrics, name="held_out.auroc")
            if not (brier and auroc and all(isinstance(v, (int, float)) for v in (brier[0], auroc[0]))):
                raise DataError(f"{metrics}: held_out.brier and held_out.auroc must start with a number each")
            lines.append(f"  held-out Brier at offset 0: {brier[0]:.4f}, AUROC {auroc[0]:.3f}")
    return "\n".join(lines)
