"""The feasibility table: the four WFIGS fires × the paper's three fleets, against the paper.

For each cell the planner's own partition (seeded sample, k-means,
routes from the default base station) is checked against the default
airframe (:class:`missions.energy.Airframe`, DJI M350 RTK class, 20 %
reserve, 5 m/s) under both energy scopes:

* ``survey``: the cluster path (what the paper's §4.1 check reads as, and
  what :func:`~groundstation.planning.planner.plan_fleet` enforces by default);
* ``sortie``: base -> cluster -> base with the climb.

Because the paper's assignment is a random sample refined by one k-means
step, feasibility is a property of a *draw*: the table gives seed 0 (the
planner's default), the minimum SD count for seed 0, and how many of
``n_seeds`` seeds are feasible.

Why it can differ from the paper (SMALL and MEDIUM fail on Palisades, SMALL
fails on Eaton): the paper gives no airframe or battery, no base station
and no seed; its Eaton and Palisades had 3 and 4 polygons, while the final
WFIGS versions here have 57 and 14 (the outline rule flies 2 and 1 of
them); and one k-means step leaves very uneven clusters (on Palisades
LARGE seed 0 the longest cluster path is ~12 km while the median is
~1.6 km), so a cell flips with the seed.
"""

from __future__ import annotations

from dataclasses import dataclass

from tqdm import tqdm

from groundstation.planning.fleet_plan import DEFAULT_SD_ALT_M, DEFAULT_SPEED_MPS
from groundstation.planning.partitioning import assess_partition, minimum_feasible_sd
from groundstation.planning.planner import FLEETS
from groundstation.planning.siting import default_base_station
from missions.densify import outline_waypoints, survey_outline
from missions.energy import Airframe
from missions.fires import load_fire

WFIGS_FIRES = ("kenneth", "hughes", "eaton", "palisades")
# Paper §7: "SMALL (13) and MEDIUM (25) fleet sizes were not sufficient for Palisades, and SMALL (13)
# was not sufficient for Eaton".
PAPER_INFEASIBLE = frozenset({("palisades", "small"), ("palisades", "medium"), ("eaton", "small")})


@dataclass(frozen=True)
class FeasibilityRow:
    fire: str
    fleet: str
    n_sd: int
    n_cd: int
    paper_feasible: bool
    survey_feasible: bool
    needed_sd: int | None
    feasible_seeds: int
    n_seeds: int
    worst_cluster_km: float
    sortie_feasible: bool
    worst_sortie_km: float

    @property
    def agrees(self) -> bool:
        return self.paper_feasible == self.survey_feasible


def feasibility_table(
    *,
    fires: tuple[str, ...] = WFIGS_FIRES,
    n_seeds: int = 10,
    iterations: int = 1,
    airframe: Airframe | None = None,
    speed_mps: float = DEFAULT_SPEED_MPS,
    sd_alt_m: float = DEFAULT_SD_ALT_M,
    progress: bool = True,
) -> list[FeasibilityRow]:
    """Rows for every fire × fleet (see the module docstring)."""
    af = airframe or Airframe()
    rows: list[FeasibilityRow] = []
    bar = tqdm(
        total=len(fires) * len(FLEETS), desc="feasibility", unit="cell", disable=not progress
    )
    for fire in fires:
        outline = survey_outline(load_fire(fire).geometry)
        wps = outline_waypoints(outline)
        base, _ = default_base_station(outline, wps)
        for fleet, (n_sd, n_cd) in FLEETS.items():
            draws = [
                assess_partition(
                    waypoints=wps,
                    n_sd=n_sd,
                    seed=s,
                    iterations=iterations,
                    base_latlon=base,
                    airframe=af,
                    speed_mps=speed_mps,
                    sd_alt_m=sd_alt_m,
                )
                for s in range(n_seeds)
            ]
            first = draws[0]
            needed = (
                n_sd
                if first.survey_feasible
                else minimum_feasible_sd(
                    waypoints=wps,
                    start=n_sd + 1,
                    seed=0,
                    iterations=iterations,
                    base_latlon=base,
                    airframe=af,
                    speed_mps=speed_mps,
                    sd_alt_m=sd_alt_m,
                    energy_scope="survey",
                )
            )
            rows.append(
                FeasibilityRow(
                    fire=fire,
                    fleet=fleet,
                    n_sd=n_sd,
                    n_cd=n_cd,
                    paper_feasible=(fire, fleet) not in PAPER_INFEASIBLE,
                    survey_feasible=first.survey_feasible,
                    needed_sd=needed,
                    feasible_seeds=sum(d.survey_feasible for d in draws),
                    n_seeds=n_seeds,
                    worst_cluster_km=first.worst_cluster_m / 1000,
                    sortie_feasible=first.sortie_feasible,
                    worst_sortie_km=first.worst_sortie_m / 1000,
                )
            )
            bar.update()
    bar.close()
    return rows


def format_table(
    rows: list[FeasibilityRow],
    *,
    airframe: Airframe | None = None,
    speed_mps: float = DEFAULT_SPEED_MPS,
) -> str:
    """The table as text, with the airframe's range for reading it."""
    af = airframe or Airframe()
    range_km = af.endurance_s(speed_mps=speed_mps) * speed_mps / 1000
    lines = [
        f"airframe {af.name}: {af.battery_wh:.1f} Wh, reserve {100 * af.reserve_frac:.0f}%, "
        f"{af.power_w(speed_mps=speed_mps):.0f} W at {speed_mps:g} m/s -> {range_km:.1f} km per battery",
        f"{'fire':<10} {'fleet':<12} {'paper':<6} {'ours':<6} {'agree':<5} {'min SD':>6} "
        f"{'ok seeds':>8} {'cluster km':>10} {'sortie':<7} {'sortie km':>9}",
    ]
    for r in rows:
        n_seeds = f"{r.feasible_seeds}/{r.n_seeds}"
        needed = "-" if r.needed_sd is None else str(r.needed_sd)
        lines.append(
            f"{r.fire:<10} {r.fleet + f' {r.n_cd}+{r.n_sd}':<12} {'ok' if r.paper_feasible else 'FAIL':<6} "
            f"{'ok' if r.survey_feasible else 'FAIL':<6} {'yes' if r.agrees else 'NO':<5} {needed:>6} "
            f"{n_seeds:>8} {r.worst_cluster_km:>10.1f} {'ok' if r.sortie_feasible else 'FAIL':<7} "
            f"{r.worst_sortie_km:>9.1f}"
        )
    lines.append(
        "ours/min SD/cluster km: seed 0, survey scope (enforced by default); ok seeds: feasible seeds "
        "of those tried; sortie: base -> cluster -> base, reported, not enforced by default."
    )
    lines.extend(explain(rows, range_km=range_km))
    return "\n".join(lines)


def explain(rows: list[FeasibilityRow], *, range_km: float) -> list[str]:
    """Why the table differs from the paper, cell by cell, from the numbers in it."""
    agree = sum(r.agrees for r in rows)
    out = [f"{agree} of {len(rows)} cells agree with the paper at seed 0."]
    for r in rows:
        if r.agrees:
            continue
        frac = f"{r.feasible_seeds}/{r.n_seeds} seeds feasible"
        if r.paper_feasible and r.feasible_seeds > 0:
            why = (
                f"the draw decides ({frac}): one k-means step from a random sample leaves uneven clusters, "
                f"the longest is {r.worst_cluster_km:.2f} km at seed 0 against {range_km:.2f} km per battery"
            )
        elif r.paper_feasible:
            why = (
                f"no seed tried works ({frac}): the longest cluster is {r.worst_cluster_km:.1f} km against "
                f"{range_km:.1f} km per battery; the paper's drones must fly farther per battery "
                "(it gives no airframe), or its perimeter was shorter (an earlier version with fewer polygons)"
            )
        else:
            why = (
                f"the paper found it infeasible, ours fits ({frac}): our airframe or outline rule "
                "(small polygons not flown) asks less of each drone than the paper's"
            )
        out.append(f"  {r.fire} {r.fleet}: {why}; at least {r.needed_sd} SDs at seed 0.")
    bad_sorties = [r for r in rows if not r.sortie_feasible]
    if bad_sorties:
        worst = max(r.worst_sortie_km for r in bad_sorties)
        out.append(
            f"Charging the flight from one base outside the fire and back (sortie scope), {len(bad_sorties)} "
            f"of {len(rows)} cells fail (sorties up to {worst:.1f} km): a 15-17 km wide fire cannot be "
            "surveyed from one base at 5 m/s on one multirotor battery, so the paper's check most "
            "likely did not charge it."
        )
    return out


__all__ = [
    "PAPER_INFEASIBLE",
    "WFIGS_FIRES",
    "FeasibilityRow",
    "explain",
    "feasibility_table",
    "format_table",
]
