"""The report's numbers: eval reports grouped into policies (one method on one task under one eval setting, over its
training seeds), and the tables built from them (pure functions of the inputs; no files, no plots).
"""

from __future__ import annotations

import re
import statistics
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from fodmp_cli.latency import lead_file_suffix
from fodmp_cli.reports import report_method
from fodmp_cli.runtime.metrics import wilson_interval
from fodmp_cli.stages.report.inputs import EvalReport

#: MetaWorld's task groups in the paper's Table I, by task name without its version suffix
METAWORLD_GROUPS = {
    "reach": "easy",
    "push": "easy",
    "button-press": "easy",
    "dial-turn": "medium",
    "door-open": "medium",
    "handle-press": "medium",
    "peg-insert-side": "hard",
    "assembly": "hard",
    "hammer": "hard",
}
#: Table I's column order; a group not listed follows, alphabetically
GROUP_ORDER = ("MetaWorld easy", "MetaWorld medium", "MetaWorld hard", "MetaWorld other", "Push-T", "catch")
_ENV_GROUPS = {"pusht": "Push-T", "catch": "catch"}
#: env config fields that make one env a different task (Push-T's observation, catch's throws)
_TASK_QUALIFIERS = ("obs_mode", "difficulty")
#: the decoder each method is defined with; another decoder is named in the method's label, e.g. ``mpd (bspline)``
_METHOD_DECODERS = {"fodmp": "prodmp", "mpd": "prodmp", "dp": "chunk", "manicm": "chunk"}
SEAM_KEYS = ("seam_velocity_jump", "nonseam_velocity_jump", "seam_accel", "nonseam_accel", "mean_squared_jerk")


def task_of(report: Mapping[str, Any]) -> tuple[str, str]:
    """``(name, env)``: MetaWorld's task without its version (``reach``), else the env, with what sets its task
    apart (``pusht (keypoints)``, ``catch (mixed)``)."""
    env = str(report["env"])
    config = report["env_config"]
    if config.get("task"):
        return re.sub(r"-v\d+$", "", str(config["task"])), env
    qualifiers = [str(config[key]) for key in _TASK_QUALIFIERS if config.get(key) is not None]
    return (f"{env} ({', '.join(qualifiers)})" if qualifiers else env), env


def task_group(task: str, env: str) -> str:
    if env == "metaworld":
        return f"MetaWorld {METAWORLD_GROUPS.get(task, 'other')}"
    return _ENV_GROUPS.get(env, env)


def group_sort_key(group: str) -> tuple[int, str]:
    return (GROUP_ORDER.index(group), "") if group in GROUP_ORDER else (len(GROUP_ORDER), group)


def method_of(report: EvalReport) -> str:
    """The method as tables name it (``fodmp``, ``mpd@1``, ``fodmp/act4``), with a decoder other than its own."""
    label = report_method(report.data, report.path)
    decoder = report.run.decoder if report.run is not None else None
    default = _METHOD_DECODERS.get(str(report.data["method"]))
    return f"{label} ({decoder})" if decoder and default and decoder != default else label


def simulated_latency_of(data: Mapping[str, Any]) -> str:
    """The eval's latency model: ``0`` (lockstep), else e.g. ``120ms``, ``measured``, with ``+rtc`` and a lead rule
    other than the default (``120ms lead0``, ``120ms predicted``), the suffix of eval's report names."""
    simulated = data.get("simulated_latency") or {}
    model = str(simulated.get("model", "0"))
    label = model + ("+rtc" if simulated.get("rtc") else "")
    if model == "0":
        return label
    # Reports from before the lead state was recorded were made under "predicted".
    lead, state = simulated.get("lead_setting", "auto"), simulated.get("lead_state", "predicted")
    return label + lead_file_suffix(lead, state, bool(simulated.get("rtc"))).replace("-", " ")


def eval_setting_of(data: Mapping[str, Any]) -> tuple[Any, ...]:
    """What the eval ran, besides the policy: reports agreeing here are comparable across training seeds."""
    seeds = data.get("seeds") or [None]
    return (simulated_latency_of(data), int(data["episodes"]), seeds[0], data.get("act_steps"))


@dataclass
class Policy:
    """One method on one task under one eval setting: its eval reports, one per trained model (training seed)."""

    task: str
    env: str
    group: str
    method: str
    latency_model: str
    recipe_name: str | None
    configuration: str | None
    setting: tuple[Any, ...]
    reports: list[EvalReport] = field(default_factory=list)
    label: str = ""  # the method, with what tells it from another policy of the same method (set by table rows)

    @property
    def seeds(self) -> list[int | None]:
        return [r.run.seed if r.run is not None else None for r in self.reports]

    @property
    def successes(self) -> list[float]:
        return [float(r.data["success_rate"]) for r in self.reports]

    @property
    def success_mean(self) -> float:
        return statistics.fmean(self.successes)

    @property
    def success_std(self) -> float | None:
        """Sample standard deviation over the training seeds; None with one."""
        return statistics.stdev(self.successes) if len(self.reports) > 1 else None

    @property
    def episodes(self) -> int:
        return sum(int(r.data["episodes"]) for r in self.reports)

    def pooled_ci(self) -> tuple[float, float]:
        """Wilson 95% interval of the success over every episode of every seed (evaluation noise only)."""
        successes = sum(round(float(r.data["success_rate"]) * int(r.data["episodes"])) for r in self.reports)
        return wilson_interval(successes, self.episodes)

    def mean_of(self, read: Callable[[Mapping[str, Any]], float | None]) -> float | None:
        """Mean over the reports of ``read(report data)``; None where any report lacks it."""
        values = [read(r.data) for r in self.reports]
        return statistics.fmean(values) if values and all(v is not None for v in values) else None

    @property
    def latency_p50(self) -> float:
        return self.mean_of(lambda d: float(d["latency_ms"]["p50"])) or 0.0

    def smoothness(self, key: str) -> float | None:
        return self.mean_of(lambda d: (d.get("smoothness") or {}).get(key))

    def trace(self) -> tuple[EvalReport, dict[str, Any]] | None:
        """The first report's recorded episode (``trace``: commanded positions per tick and the seams)."""
        for report in self.reports:
            trace = report.data.get("trace")
            if isinstance(trace, dict) and trace.get("commanded") and trace.get("dt"):
                return report, trace
        return None


def policies_of(reports: Iterable[EvalReport]) -> tuple[list[Policy], list[str]]:
    """Reports grouped into policies (same method, task, training configuration and eval setting), in table order,
    and notes on reports left out (a second report of one trained model under one setting)."""
    by_key: dict[tuple[Any, ...], Policy] = {}
    notes = []
    for report in reports:
        task, env = task_of(report.data)
        method = method_of(report)
        run = report.run
        configuration = run.configuration if run is not None else None
        setting = eval_setting_of(report.data)
        key = (env, task, method, configuration, setting)
        policy = by_key.get(key)
        if policy is None:
            policy = by_key[key] = Policy(
                task=task,
                env=env,
                group=task_group(task, env),
                method=method,
                latency_model=simulated_latency_of(report.data),
                recipe_name=run.recipe_name if run is not None else None,
                configuration=configuration,
                setting=setting,
            )
        digest = report.data.get("model_sha256")
        twin = next((r for r in policy.reports if digest and r.data.get("model_sha256") == digest), None)
        if twin is not None:
            notes.append(f"{report.path}: the same model and eval setting as {twin.path}; counted once")
            continue
        policy.reports.append(report)
    policies = sorted(
        by_key.values(),
        key=lambda p: (group_sort_key(p.group), p.task, _method_sort_key(p.method), p.latency_model, str(p.setting)),
    )
    _label(policies)
    return policies, notes


def _label(policies: Sequence[Policy]) -> None:
    """A policy's label is its method, plus the eval's latency model when simulated, plus what tells it from another
    policy of that label on the same task: its recipe's name, else its eval seeds, else its configuration's
    fingerprint, each added only where the ones before leave two policies alike."""
    for policy in policies:
        policy.label = policy.method + ("" if policy.latency_model == "0" else f" @{policy.latency_model}")
    qualifiers: list[Callable[[Policy], str | None]] = [
        lambda p: f"[{p.recipe_name}]" if p.recipe_name else None,
        lambda p: f"(seeds {p.setting[2]}+{p.setting[1]})",
        lambda p: f"[{p.configuration}]" if p.configuration else None,
    ]
    for qualify in qualifiers:
        alike: dict[tuple[str, str], list[Policy]] = {}
        for policy in policies:
            alike.setdefault((policy.task, policy.label), []).append(policy)
        for same in alike.values():
            if len(same) > 1 and len({qualify(p) for p in same}) > 1:
                for policy in same:
                    qualifier = qualify(policy)
                    policy.label += f" {qualifier}" if qualifier else ""


# -------------------------------------------------------------------------------------------------------------
# formatting


def percent(value: float | None, digits: int = 1) -> str:
    return "n/a" if value is None else f"{100 * value:.{digits}f}%"


def mean_std(mean: float, std: float | None) -> str:
    return f"{100 * mean:.1f}%" if std is None else f"{100 * mean:.1f} ± {100 * std:.1f}%"


def number(value: float | None, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}g}"


def seeds_text(policy: Policy) -> str:
    seeds = policy.seeds
    known = [str(s) for s in seeds if s is not None]
    unknown = len(seeds) - len(known)
    return ", ".join(known + ([f"{unknown} unknown"] if unknown else [])) or "unknown"


# -------------------------------------------------------------------------------------------------------------
# tables: (headers, rows) of strings, plus the numbers behind them for --json


@dataclass
class Table:
    headers: list[str]
    rows: list[list[str]]
    data: list[dict[str, Any]]


def methods_table(policies: Sequence[Policy]) -> Table:
    """The paper's Table I: a row per method (by its label: with a simulated latency or a variant), success per task
    group (the mean over the group's tasks; +- the standard deviation over training seeds of that mean, over the
    seeds every task has), and the plan latency p50 averaged over its tasks."""
    groups = sorted({p.group for p in policies}, key=group_sort_key)
    tasks_in_group = {g: {p.task for p in policies if p.group == g} for g in groups}
    labels = sorted({p.label for p in policies}, key=_method_sort_key)
    rows, data = [], []
    for label in labels:
        mine = [p for p in policies if p.label == label]
        row = [label]
        entry: dict[str, Any] = {"method": label, "groups": {}}
        for group in groups:
            cell = [p for p in mine if p.group == group]
            if not cell:
                row.append("")
                continue
            mean = statistics.fmean(p.success_mean for p in cell)
            std, seeds = _group_seed_std(cell)
            text = mean_std(mean, std)
            if len(cell) < len(tasks_in_group[group]):
                text += f" ({len(cell)}/{len(tasks_in_group[group])} tasks)"
            row.append(text)
            entry["groups"][group] = {"success_mean": mean, "success_std": std, "seeds": seeds, "tasks": len(cell)}
        latency = statistics.fmean(p.latency_p50 for p in mine)
        row.append(f"{latency:.3g}")
        entry["latency_p50_ms"] = latency
        rows.append(row)
        data.append(entry)
    return Table(["method", *groups, "plan p50 ms"], rows, data)


#: Table I's row order: the baselines, then the paper's methods
_METHOD_ORDER = ("dp", "manicm", "mpd", "fodmp")


def _method_sort_key(label: str) -> tuple[int, str]:
    base = re.split(r"[@/ ]", label, maxsplit=1)[0]
    return (_METHOD_ORDER.index(base), label) if base in _METHOD_ORDER else (len(_METHOD_ORDER), label)


def _group_seed_std(policies: Sequence[Policy]) -> tuple[float | None, int]:
    """The sample std over training seeds of the group's mean success, over the seeds every task has; (None, n)
    with fewer than two such seeds."""
    per_task: list[dict[int, float]] = []
    for policy in policies:
        by_seed = {s: v for s, v in zip(policy.seeds, policy.successes, strict=True) if s is not None}
        per_task.append(by_seed)
    common = set.intersection(*(set(t) for t in per_task)) if per_task else set()
    if len(common) < 2:
        return None, len(common)
    means = [statistics.fmean(t[s] for t in per_task) for s in sorted(common)]
    return statistics.stdev(means), len(common)


def tasks_table(policies: Sequence[Policy]) -> Table:
    simulated = any(p.latency_model != "0" for p in policies)
    headers = ["task", "group", "method", "training seeds", "episodes", "success", "95% CI", "score", "calls/plan"]
    headers += ["plan p50 ms"] + (["simulated latency"] if simulated else [])
    rows, data = [], []
    for p in policies:
        low, high = p.pooled_ci()
        score = p.mean_of(lambda d: float(d["mean_score"]) if "mean_score" in d else None)
        calls = sorted({str(r.data.get("network_calls_per_plan", "?")) for r in p.reports})
        row = [p.task, p.group, p.label, seeds_text(p), str(p.episodes), mean_std(p.success_mean, p.success_std)]
        row += [f"{percent(low)}-{percent(high)}", number(score), "/".join(calls), f"{p.latency_p50:.3g}"]
        rows.append(row + ([p.latency_model] if simulated else []))
        data.append(
            {
                "task": p.task,
                "env": p.env,
                "group": p.group,
                "method": p.label,
                "training_seeds": p.seeds,
                "episodes": p.episodes,
                "success_rates": p.successes,
                "success_mean": p.success_mean,
                "success_std": p.success_std,
                "success_ci95_pooled": [low, high],
                "mean_score": score,
                "latency_p50_ms": p.latency_p50,
                "simulated_latency": p.latency_model,
                "reports": [str(r.path) for r in p.reports],
            }
        )
    return Table(headers, rows, data)


def seams_table(policies: Sequence[Policy]) -> Table:
    """The seam metrics of every policy: velocity jump and acceleration where a plan took over against elsewhere
    (reports from before the jumps were recorded show n/a), and the mean squared jerk."""
    headers = ["task", "method", "seam v-jump", "elsewhere v-jump", "seam / elsewhere"]
    headers += ["seam accel", "elsewhere accel", "mean sq. jerk"]
    rows, data = [], []
    for p in policies:
        values = {key: p.smoothness(key) for key in SEAM_KEYS}
        jump, other = values["seam_velocity_jump"], values["nonseam_velocity_jump"]
        if jump is None or not other:
            jump, other = values["seam_accel"], values["nonseam_accel"]  # the same ratio (both scale by dt)
        ratio = jump / other if jump is not None and other else None
        rows.append(
            [
                p.task,
                p.label,
                number(values["seam_velocity_jump"]),
                number(values["nonseam_velocity_jump"]),
                "n/a" if ratio is None else f"{ratio:.2f}x",
                number(values["seam_accel"]),
                number(values["nonseam_accel"]),
                number(values["mean_squared_jerk"]),
            ]
        )
        data.append({"task": p.task, "method": p.label, **values, "seam_to_elsewhere": ratio})
    return Table(headers, rows, data)


def simulated_latency_table(policies: Sequence[Policy]) -> Table | None:
    """What simulated latency did to the plans (docs/latency.md), for the policies evaluated under it."""
    timed = [p for p in policies if p.latency_model != "0"]
    if not timed:
        return None
    headers = ["task", "method", "latency model", "lead ticks", "delay p50 ms", "late plans", "held ticks"]
    rows, data = [], []
    for p in timed:
        blocks = [r.data.get("simulated_latency") or {} for r in p.reports]
        leads = sorted({int(t) for b in blocks for t in b.get("lead_ticks", [])})
        delays = [(b.get("applied_delay_ms") or {}).get("p50") for b in blocks]
        delay = statistics.fmean(delays) if all(d is not None for d in delays) else None
        plans, late = sum(int(b.get("plans", 0)) for b in blocks), sum(int(b.get("late_plans", 0)) for b in blocks)
        ticks, held = sum(int(b.get("ticks", 0)) for b in blocks), sum(int(b.get("held_ticks", 0)) for b in blocks)
        rows.append(
            [
                p.task,
                p.label,
                p.latency_model,
                ",".join(map(str, leads)),
                number(delay),
                f"{late}/{plans}",
                f"{held}/{ticks}",
            ]
        )
        data.append(
            {
                "task": p.task,
                "method": p.label,
                "model": p.latency_model,
                "lead_ticks": leads,
                "applied_delay_p50_ms": delay,
                "late_plans": late,
                "plans": plans,
                "held_ticks": held,
                "ticks": ticks,
            }
        )
    return Table(headers, rows, data)


def episode_groups_table(policies: Sequence[Policy]) -> Table | None:
    """Success per episode group (e.g. catch's easy/medium/hard throws), pooled over training seeds."""
    grouped = [p for p in policies if any(r.data.get("success_by_group") for r in p.reports)]
    if not grouped:
        return None
    names = sorted({name for p in grouped for r in p.reports for name in (r.data.get("success_by_group") or {})})
    order = {"easy": 0, "medium": 1, "hard": 2}
    names.sort(key=lambda n: (order.get(n, 3), n))
    rows, data = [], []
    for p in grouped:
        row, entry = [p.task, p.label], {"task": p.task, "method": p.label, "groups": {}}
        for name in names:
            parts = [(r.data.get("success_by_group") or {}).get(name) for r in p.reports]
            parts = [part for part in parts if part]
            episodes = sum(int(part["episodes"]) for part in parts)
            successes = sum(int(part["successes"]) for part in parts)
            if not episodes:
                row.append("")
                continue
            row.append(f"{percent(successes / episodes)} ({episodes})")
            entry["groups"][name] = {"successes": successes, "episodes": episodes}
        rows.append(row)
        data.append(entry)
    return Table(["task", "method", *[f"{n} (episodes)" for n in names]], rows, data)


def sources_table(policies: Sequence[Policy]) -> Table:
    headers = ["report", "task", "method", "training seed", "recipe", "model sha256", "eval seeds"]
    rows, data = [], []
    for p in policies:
        for r in p.reports:
            seeds = r.data.get("seeds") or []
            span = f"{seeds[0]}..{seeds[-1]}" if seeds else ""
            seed = r.run.seed if r.run is not None else None
            recipe = r.run.recipe_name if r.run is not None else None
            digest = str(r.data.get("model_sha256", ""))[:12]
            rows.append([str(r.path), p.task, p.label, "" if seed is None else str(seed), recipe or "", digest, span])
            data.append({"report": str(r.path), "task": p.task, "method": p.label, "training_seed": seed})
    return Table(headers, rows, data)
