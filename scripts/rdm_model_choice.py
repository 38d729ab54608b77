"""The RDM-only generator for the cascade, chosen on the paper campaign's validation drives: the shipped
generator_rdm.pt (trained on the single-chip radar's frozen-split drives) against three trained on the campaign's
cascade training drives (truth labels, rdm features, seeds 0-2). Each at its best validation F1; nothing of the
test split is read.

    python scripts/rdm_model_choice.py DATA reports/paper/rdm_model

DATA is the data folder of the paper campaign's data step (mmemp study reports/paper/study.toml --data DATA);
the three runs go to DATA/models/rdm_truth_s<seed> (reused when present). Writes OUT/choice.json and
OUT/timings.json."""
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from mmemp.data import RdmDataset
from mmemp.models.checkpoint import load_generator
from mmemp.models.infer import RDM_MODEL
from mmemp.models.train import TrainConfig, evaluate_cells
from mmemp.studies.ablation import RECIPE_KEYS, campaign_drives
from mmemp.studies.common import code_version, generator_run
from mmemp.studies.recipe import load_recipe

data = Path(sys.argv[1])
out = Path(sys.argv[2])
r = load_recipe("reports/paper/table1/study.toml", data_dir=data, known_keys=RECIPE_KEYS)
split, names, stores, cats = campaign_drives(r)
train = [stores[n] for n in names["train"]]
val = [stores[n] for n in names["validation"]]
t0 = time.time()
over = {"features": "rdm", "labels": "truth", "epochs": 8, "threads": 2}
seeds = [0, 1, 2]
models = {"shipped generator_rdm.pt": Path(RDM_MODEL)}
for s in seeds:
    models[f"cascade rdm s{s}"] = generator_run(r, f"rdm_truth_s{s}", over, s, train, val)
train_s = round(time.time() - t0, 1)
ds = RdmDataset(val, "truth", "rdm")
rows = {}
for name, ck in models.items():
    g = load_generator(ck, "cpu")
    cfg = TrainConfig()  # evaluate_cells reads only the focal loss's alpha and gamma (the defaults of every model)
    with torch.no_grad():
        v = evaluate_cells(g.net, ds, cfg, torch.device("cpu"))
    rows[name] = {k: v[k] for k in ("f1", "precision", "recall", "ap", "threshold")}
    rows[name]["stored_threshold"] = g.threshold
    print(name, rows[name], flush=True)
cas = [rows[f"cascade rdm s{s}"]["f1"] for s in seeds]
mean, sd = float(np.mean(cas)), float(np.std(cas, ddof=1))
ship = rows["shipped generator_rdm.pt"]["f1"]
choice = "cascade rdm" if mean - ship > 2 * sd else ("shipped generator_rdm.pt" if ship - mean > 2 * sd else "tie")
doc = {"question": "which RDM-only generator for the cascade radar, chosen on validation",
       "validation_drives": names["validation"], "validation_frames": len(ds), "train_drives": names["train"],
       "rule": "higher cell F1 on the campaign's validation drives (truth labels, each model at its best threshold "
               "there); a difference within 2 seed standard deviations of the cascade models is a tie, which keeps "
               "the shipped model",
       "models": rows, "cascade_f1_mean": mean, "cascade_f1_seed_sd": sd, "choice": choice,
       "training": {**over, "seeds": seeds}, "code_version": code_version()}
out.mkdir(parents=True, exist_ok=True)
(out / "choice.json").write_text(json.dumps(doc, indent=1) + "\n")
(out / "timings.json").write_text(json.dumps({"train_s": train_s, "total_s": round(time.time() - t0, 1)}) + "\n")
print("choice:", choice)
