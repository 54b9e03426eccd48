"""A LeRobot dataset of handful's export, read with pyarrow as LeRobot
reads it, against the trial logs it came from.

argv: the dataset directory, then `--lerobot` to load it with lerobot's
own LeRobotDataset as well (where lerobot is installed). Checks the
layout and types of format v3.0 (as lerobot 0.4.4 writes them), the
indices, the splits, and every frame's values against the hand and arm
states of its trial in its log, as float32. Prints JSON: what it counted
and the problems found.
"""

import json
import sys
from collections import defaultdict
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
from mcap.reader import make_reader

root = Path(sys.argv[1])
problems = []
info = json.loads((root / "meta/info.json").read_text())
fps = info["fps"]
feats = info["features"]
if info["codebase_version"] != "v3.0":
    problems.append(f"codebase_version {info['codebase_version']}")
for key, n in (("observation.state", 112), ("action", 10)):
    if feats[key]["shape"] != [n] or len(feats[key]["names"]) != n:
        problems.append(f"{key}: shape {feats[key]['shape']}")

# The frames' columns and types as lerobot writes them.
want = [
    ("observation.state", "fixed_size_list<element: float>[112]"),
    ("action", "fixed_size_list<element: float>[10]"),
    ("timestamp", "float"),
    ("frame_index", "int64"),
    ("episode_index", "int64"),
    ("index", "int64"),
    ("task_index", "int64"),
]
data_files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
tables = [pq.read_table(f) for f in data_files]
for f, t in zip(data_files, tables):
    got = [(x.name, str(x.type)) for x in t.schema]
    if got != want:
        problems.append(f"{f.name}: schema {got}")
data = pa.concat_tables(tables)
rows = data.to_pydict()
n = data.num_rows
if rows["index"] != list(range(n)):
    problems.append("index is not 0..N-1")
if n != info["total_frames"]:
    problems.append(f"{n} frames, info says {info['total_frames']}")

eps = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
tasks = pq.read_table(root / "meta/tasks.parquet")
task_text = dict(zip(tasks.column("task_index").to_pylist(), tasks.column("__index_level_0__").to_pylist()))
if len(eps) != info["total_episodes"]:
    problems.append(f"{len(eps)} episodes, info says {info['total_episodes']}")
at = 0
for i, e in enumerate(eps):
    if e["episode_index"] != i or e["dataset_from_index"] != at or e["length"] != e["dataset_to_index"] - at:
        problems.append(f"episode {i}: indices {e['dataset_from_index']}..{e['dataset_to_index']}")
    lo, hi = e["dataset_from_index"], e["dataset_to_index"]
    if rows["episode_index"][lo:hi] != [i] * (hi - lo) or rows["frame_index"][lo:hi] != list(range(hi - lo)):
        problems.append(f"episode {i}: frame or episode indices")
    if any(abs(t - k / fps) > 1e-6 for k, t in enumerate(rows["timestamp"][lo:hi])):
        problems.append(f"episode {i}: timestamps are not frame_index / fps")
    if task_text[rows["task_index"][lo]] not in e["tasks"]:
        problems.append(f"episode {i}: task")
    at = hi

# The splits: ranges of episodes in info, the same as each episode's
# column, no pile in two.
by_split = defaultdict(list)
for e in eps:
    by_split[e["split"]].append(e["episode_index"])
for name, rng in info["splits"].items():
    a, b = map(int, rng.split(":"))
    if by_split[name] != list(range(a, b)):
        problems.append(f"split {name}: {rng} is not its episodes")
pile_splits = defaultdict(set)
for e in eps:
    pile_splits[e["pile"]].add(e["split"])
shared = [p for p, s in pile_splits.items() if len(s) > 1]
if shared:
    problems.append(f"piles in two splits: {shared[:5]}")

# Every frame against its log: the hand states from the trial's start to
# its end, the wrist of the arm state last read before each.
def frames_of(log):
    out = defaultdict(list)
    labels = {}
    wrench = [0.0] * 6
    open_trial = None
    with open(log, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.message_encoding != "json" or not schema.name.startswith("handful."):
                continue
            kind = channel.topic.split("/", 2)[2]
            m = json.loads(message.data)
            if kind == "arm/state":
                wrench = m["wrench"]
            elif kind == "trial/event":
                if m["phase"] == "start":
                    open_trial = m["trial_id"]
                    out[open_trial] = []
                elif m["phase"] == "end":
                    open_trial = None
                if m.get("label") is not None:
                    labels[m["trial_id"]] = m["label"]
            elif kind == "hand/state" and open_trial is not None:
                t = m["tactile"]
                out[open_trial].append(m["joints"] + t["palm"] + t["f1"] + t["f2"] + t["f3"] + m["strain"] + wrench)
    return out, labels

logs = {}
checked = 0
state = rows["observation.state"]
for e in eps:
    if e["log"] not in logs:
        logs[e["log"]] = frames_of(e["log"])
    frames, labels = logs[e["log"]]
    ours = frames[e["trial_id"]]
    lo, hi = e["dataset_from_index"], e["dataset_to_index"]
    if len(ours) != hi - lo:
        problems.append(f"trial {e['trial_id']}: {len(ours)} hand states, {hi - lo} frames")
        continue
    f32 = lambda v: pa.array(v, pa.float64()).cast(pa.float32()).to_pylist()
    for k, want_row in enumerate(ours):
        if state[lo + k] != f32(want_row):
            problems.append(f"trial {e['trial_id']} frame {k}: state differs")
            break
        checked += 1
    if labels.get(e["trial_id"]) != e["count"]:
        problems.append(f"trial {e['trial_id']}: count {e['count']}, label {labels.get(e['trial_id'])}")

out = {
    "problems": problems,
    "frames": n,
    "frames_checked": checked,
    "episodes": len(eps),
    "splits": {k: len(v) for k, v in by_split.items()},
    "piles": len(pile_splits),
    "data_files": len(data_files),
    "counts": [e["count"] for e in eps],
}
if "--lerobot" in sys.argv:
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    ds = LeRobotDataset("local/handful", root=str(root))
    loader = torch.utils.data.DataLoader(ds, batch_size=64, shuffle=True)
    batch = next(iter(loader))
    last = ds[len(ds) - 1]
    out["lerobot"] = {
        "frames": len(ds),
        "episodes": ds.num_episodes,
        "fps": ds.fps,
        "batch_state": list(batch["observation.state"].shape),
        "batch_action": list(batch["action"].shape),
        "task": last["task"],
        "last_state_matches": last["observation.state"].tolist() == state[-1],
        "episode_fields": [c for c in ds.meta.episodes.column_names if c in ("count", "pile", "split")],
    }
print(json.dumps(out))
