"""The Foxglove layout of ``propid view`` (and of an archive opened in Foxglove), built with
the ``foxglove-sdk``'s layout types: the 3D scene, plots of the contact force fy and the
window tests' R², the subtask timeline and the estimates table.

``python -m propid.services.layout [RIG] > deploy/foxglove-layout.json`` writes it (the shipped
file is rig ``rig1``'s; topics carry the rig name, as the recorder's do).
"""

from __future__ import annotations

import json
import sys
from typing import Any

from .session import ESTIMATES, SAMPLE, STATE, key

SCENE = "view/scene"


def layout(rig: str = "rig1") -> dict[str, Any]:
    """The layout as the JSON object Foxglove imports."""
    import foxglove.layouts as fl

    est = key(rig, ESTIMATES)
    # message paths quote the topic (its name has no leading "/")
    sample, state = f'"{key(rig, SAMPLE)}"', f'"{key(rig, STATE)}"'
    scene = fl.ThreeDeePanel(
        title="scene: table, hole and peg from the current estimates",
        config=fl.ThreeDeeConfig(
            topics={key(rig, SCENE): fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
            follow_tf="world",
        ),
    )
    force = fl.PlotPanel(
        title="contact force (N)",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value=f"{sample}.fy", label="fy"),
                fl.PlotSeries(value=f"{sample}.fx", label="fx"),
            ]
        ),
    )
    r2 = fl.PlotPanel(
        title="window test R²",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value=f'{state}.hypotheses[:]{{role=="{role}"}}.r2', label=role)
                for role in ("current", "next")
            ],
            min_y_value=0.9,
            max_y_value=1.0,
        ),
    )
    timeline = fl.StateTransitionsPanel(
        title="subtask",
        config=fl.StateTransitionsConfig(
            paths=[fl.StateTransitionsSeries(value=f"{state}.name", label="subtask")]
        ),
    )
    table = fl.TablePanel(title="estimates (m) ± std", config=fl.TableConfig(topic_path=est))

    def split(direction: Any, *items: tuple[float, Any]) -> Any:
        return fl.SplitContainer(
            direction=direction, items=[fl.SplitItem(proportion=p, content=c) for p, c in items]
        )

    content = split(
        "row",
        (1.2, split("column", (2.0, scene), (1.0, table))),
        (1.0, split("column", (1.0, force), (1.0, r2), (0.6, timeline))),
    )
    return json.loads(fl.Layout(content=content).to_json())


if __name__ == "__main__":
    print(json.dumps(layout(sys.argv[1] if len(sys.argv) > 1 else "rig1"), indent=2))
