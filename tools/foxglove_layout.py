"""Write docs/foxglove-layout.json: the 3D scene, error plots, indicators, link table and events.

    .venv/bin/python tools/foxglove_layout.py [--robots 4] [--out docs/foxglove-layout.json]

Built with foxglove-sdk's ``foxglove.layouts`` (the layout format of the Foxglove app). The 3D
panel looks straight down on frame ``world``, centred on the default reference path; the plots
show each robot's position error e_x, e_y (/robot/<i>/error) and the running indicators
(/indicators); the table shows /links.links, the log panel /events. Import it in Foxglove with
Layouts -> Import from file, with run.mcap open or connected to ``--foxglove``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def build(robots=4) -> dict:
    import foxglove.layouts as fl
    import numpy as np

    from formation import config, scenario
    from formation.foxglove_view import robot_colour

    sc = scenario.build(config.resolve({}))
    lap = np.array([sc.reference.path.at(t)[0] for t in np.linspace(0, sc.reference.path.lap_time, 200)])
    lo, hi = lap.min(axis=0), lap.max(axis=0)
    centre = (round(float(lo[0] + hi[0]) / 2, 3) + 0.0, round(float(lo[1] + hi[1]) / 2, 3) + 0.0, 0.0)

    def hexcol(i):
        r, g, b = robot_colour(i, robots)
        return "#%02x%02x%02x" % (int(255 * r), int(255 * g), int(255 * b))

    scene = fl.ThreeDeePanel(title="formation (top view)", config=fl.ThreeDeeConfig(
        follow_tf="world",
        camera_state=fl.ThreeDeeCameraState(perspective=False, distance=2.2, phi=0.0, theta_offset=0.0,
                                            target=centre),
        topics={"/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True)}))
    errors = fl.PlotPanel(title="position error e (m)", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"/robot/{i + 1}/error.{c}", label=f"{c} {i + 1}", color=hexcol(i),
                             line_style="solid" if c == "e_x" else "dashed")
               for i in range(robots) for c in ("e_x", "e_y")],
        show_legend=True, y_axis_label="m"))
    indicators = fl.PlotPanel(title="running indicators", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"/indicators.{k}", label=k) for k in ("P_ind", "P_form", "P_total")],
        show_legend=True))
    links = fl.TablePanel(title="links: msgs/s and B/s", config=fl.TableConfig(topic_path="/links.links"))
    events = fl.LogPanel(title="events", config=fl.LogConfig(topic_to_render="/events"))
    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=scene),
        fl.SplitItem(proportion=2, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=2, content=errors),
            fl.SplitItem(proportion=1, content=indicators),
            fl.SplitItem(proportion=1, content=links),
            fl.SplitItem(proportion=1, content=events)]))]))
    return json.loads(layout.to_json())


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--out", default=str(ROOT / "docs" / "foxglove-layout.json"))
    args = ap.parse_args()
    with open(args.out, "w") as f:
        json.dump(build(args.robots), f, indent=2)
        f.write("\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
