"""Segment-level train / validation / test split, stratified by regime and turbulence level.

Whole segments go to one split, so no test segment contributes a single training pair.
"""

from __future__ import annotations

import numpy as np
import pandas as pd


def stratified_split(labels: pd.DataFrame, train_fraction: float, seed: int,
                     strata: tuple[str, ...] = ("regime", "turbulence")) -> pd.Series:
    """Assign each segment to 'train' or 'test'.

    Every stratum gets floor(f n_s) or ceil(f n_s) training segments (within one segment of the
    target share); the strata that round up are chosen by largest remainder (ties broken by the
    seeded generator) so the total is round(f N). That keeps a test split even when every
    stratum is tiny, as in the CI smoke data.

    Args:
        labels: one row per segment, indexed by segment_id, with the ``strata`` columns.
        train_fraction: target share of training segments.
        seed: seed of the shuffles.

    Returns:
        Series indexed by segment_id with values 'train' / 'test'.
    """
    rng = np.random.default_rng([seed, 0x5E6])
    groups = [g.index.to_numpy() for _, g in labels.sort_index().groupby(list(strata), sort=True)]
    target = np.array([train_fraction * len(g) for g in groups])
    n_train = np.floor(target).astype(int)
    extra = int(round(train_fraction * len(labels))) - int(n_train.sum())
    remainder = target - n_train
    order = np.lexsort((rng.random(len(groups)), -remainder))
    n_train[order[:max(extra, 0)]] += 1
    out = pd.Series("test", index=labels.index, name="split", dtype=object)
    for ids, k in zip(groups, n_train):
        out.loc[rng.permutation(ids)[:k]] = "train"
    return out


def three_way_split(labels: pd.DataFrame, train_fraction: float, validation_fraction: float,
                    seed: int, strata: tuple[str, ...] = ("regime", "turbulence")) -> pd.Series:
    """Assign each segment to 'train', 'val' or 'test', stratified.

    The test split is exactly ``stratified_split(labels, train_fraction, seed)``'s (so adding the
    validation split leaves the test segments unchanged); ``validation_fraction`` of the rest
    goes to 'val' by the same stratified rule with its own shuffle.
    """
    out = stratified_split(labels, train_fraction, seed, strata)
    rest = labels.loc[out.index[out == "train"]]
    inner = stratified_split(rest, 1.0 - validation_fraction, seed + 0x7A1, strata)
    out.loc[inner.index[inner == "test"]] = "val"
    return out
