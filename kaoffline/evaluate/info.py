"""`ka info PATH`: a readable summary of a kaoffline dataset, run directory, predictor or eval output."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from kaoffline.data.schema import DataError


def kind_of(path: Path) -> str:
    path = Path(path)
    if (path / "meta/info.json").is_file() and (path / "meta/kaoffline.json").is_file():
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
        raise DataError(f"{path}: a LeRobot dataset, but not a kaoffline one (no meta/kaoffline.json)")
    raise DataError(f"{path}: not a kaoffline dataset, MCAP recording, run directory, predictor or eval output")


def describe(path: str | Path) -> str:
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such file or folder")
    return {"dataset": _dataset, "mcap": _mcap, "run": _run, "eval": _eval, "predictor": _predictor}[kind_of(path)](path)


def _dataset(path: Path) -> str:
    from kaoffline.data.card import dataset_card

    return dataset_card(path)


def _mcap(path: Path) -> str:
    from kaoffline.data.mcap_io import mcap_summary

    meta, n = mcap_summary(path)
    return f"{path}: MCAP recording of {n} episodes, env {meta.get('env_id')}, behaviour policy {meta.get('behaviour_policy', {}).get('spec')}"


def _run(path: Path) -> str:
    cfg = json.loads((path / "config.json").read_text()) if (path / "config.json").exists() else {}
    lines = [f"{path}: `ka train policy` run directory",
             f"  env {cfg.get('env_id')} zone {cfg.get('zone')}  ca {cfg.get('ca')}  her {cfg.get('her')}  mode {cfg.get('mode')}  "
             f"workers {cfg.get('workers')}  seed {cfg.get('seed')}  precision {cfg.get('precision')}",
             f"  datasets: {', '.join(cfg.get('datasets') or []) or 'none'}  predictor: {cfg.get('predictor') or 'none'}"]
    if (path / "progress.csv").exists():
        rows = list(csv.DictReader((path / "progress.csv").open()))
        if rows:
            best = max(rows, key=lambda r: float(r["test_success_rate"]))
            last = rows[-1]
            lines += [f"  epochs done: {last['epoch']} of {cfg.get('epochs')}  env steps {last['env_steps']}  "
                      f"wall {float(last['wall_time_s']):.0f} s",
                      f"  last test success {float(last['test_success_rate']):.0%}  mean Q {float(last['mean_q']):.2f}  "
                      f"best {float(best['test_success_rate']):.0%} (epoch {best['epoch']})"]
    for name in ("best", "last"):
        if (path / "checkpoints" / name).is_dir():
            lines.append(f"  checkpoint {name}: {path / 'checkpoints' / name}")
    return "\n".join(lines)


def _eval(path: Path) -> str:
    e = json.loads((path / "eval.json").read_text())
    lo, hi = e["ci95"]
    lines = [f"{path}: `ka eval` of {e.get('policy')} on {e.get('env_id')} (zone {e.get('zone')})",
             f"  {e['n_episodes']} episodes: success {e['success_rate']:.1%} (95% CI {lo:.1%}-{hi:.1%})"]
    for z, v in e.get("zones", {}).items():
        if v["n_episodes"]:
            lines.append(f"  {z}: {v['success_rate']:.1%} of {v['n_episodes']}")
    return "\n".join(lines)


def _predictor(path: Path) -> str:
    cfg = json.loads((path / "config.json").read_text())
    lines = [f"{path}: rewards predictor for {cfg.get('env_id')} (p = {cfg.get('horizon')}, {cfg.get('layers')} x "
             f"{cfg.get('hidden')} tanh, obs {cfg.get('obs_dim')})"]
    for d in cfg.get("source", {}).get("datasets", []):
        lines.append(f"  trained on {d['path']} ({d['episodes']} episodes)")
    if (path / "metrics.json").exists():
        m = json.loads((path / "metrics.json").read_text()).get("held_out", {})
        if m:
            lines.append(f"  held-out Brier at offset 0: {m['brier'][0]:.4f}, AUROC {m['auroc'][0]:.3f}")
    return "\n".join(lines)
