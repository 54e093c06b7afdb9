"""The paper's published numbers (its Tables 1-3, quoted from its text) and why ours differ in
scale. Nothing else of the paper's is used as a number anywhere in the project."""

from __future__ import annotations

from typing import Any

#: The paper's Table 1 as published: our name -> (dataset size in segments, epochs, learning
#: rate, nodes per hidden layer, models in the ensemble, ITL, FTL).
TABLE1: dict[str, tuple] = {
    "t1-initial": (50, 50, 0.001, 64, 5, 188.73, 7.29),
    "t1-paper-2": (50, 50, 0.005, 64, 5, 97.72, 1.98),
    "t1-paper-3": (1000, 50, 0.001, 64, 10, 189.38, 9.21),
    "t1-paper-4": (1000, 50, 0.001, 128, 50, 175.01, 4.02),
}
#: The paper's values (its Tables 1-3, quoted from the paper's text) and nothing else.
PAPER: dict[str, Any] = {
    "table1": {name: row[5:] for name, row in TABLE1.items()},
    "table2": {"optimizer": "Adam", "lr": 0.005, "epochs": 100, "n_segments": 1000,
               "members": 50, "final_total_loss": 1.4851},
    "table3": {"gmr": {"mse_n": 0.1525, "rmse_n": 0.3905, "mae_n": 0.3282},
               "standard_nn": {"mse_n": 0.0330, "rmse_n": 0.1816, "mae_n": 0.1536},
               "pinn": {"mse_n": 0.0005, "rmse_n": 0.0216, "mae_n": 0.0153}},
}
#: Why our one-step errors sit orders of magnitude below the paper's (Table 3).
TABLE3_SCALE = ("The paper's values are on its own normalisation of GUAM data, with models "
                "predicting the absolute next state; ours are 5 ms increments of our simulator's "
                "data, min-max normalised over the training split, scored against the truth, so "
                "every model sits near the sensor-noise floor and the scales differ by orders of "
                "magnitude: compare the ranking, not the values.")
