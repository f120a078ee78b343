"""Agreement of derived footprints with reference footprints (e.g. ``--footprints auto`` against
the BGT): per reference building its IoU with the derived polygon that overlaps it most, and the
counts of missed, merged and split buildings.

- **missed**: less than half of the reference building lies inside derived polygons;
- **merged**: the reference building shares its derived polygon with other reference buildings
  (each with at least half of its area inside that polygon): a row of houses found as one block;
- **split**: at least two derived polygons each cover 20 % or more of the reference building;
- **extra**: derived polygons that touch no reference building (buildings the reference lacks,
  or false detections);
- **matched**: one-to-one pairs with IoU >= 0.5.
"""
from __future__ import annotations

import numpy as np
import shapely


def footprint_agreement(derived, reference) -> dict:
    d = np.asarray(list(derived), dtype=object)
    r = np.asarray(list(reference), dtype=object)
    tree = shapely.STRtree(d) if len(d) else None
    iou = np.zeros(len(r))
    covered = np.zeros(len(r))
    best = np.full(len(r), -1)
    big_parts = np.zeros(len(r), int)
    holders: dict[int, list[int]] = {}
    for i, g in enumerate(r):
        idx = tree.query(g, predicate="intersects") if tree is not None else []
        if len(idx) == 0:
            continue
        inter = shapely.area(shapely.intersection(g, d[idx]))
        area = shapely.area(g)
        covered[i] = inter.sum() / area
        j = int(idx[int(np.argmax(inter))])
        best[i] = j
        iou[i] = float(inter.max() / shapely.area(shapely.union(g, d[j])))
        big_parts[i] = int(np.count_nonzero(inter >= 0.2 * area))
        for jj, a in zip(idx, inter):
            if a >= 0.5 * area:
                holders.setdefault(int(jj), []).append(i)
    merged = np.zeros(len(r), bool)
    for refs in holders.values():
        if len(refs) > 1:
            merged[refs] = True
    missed = covered < 0.5
    touched = set(int(j) for j in best if j >= 0)
    if tree is not None:
        rt = shapely.STRtree(r)
        extra = sum(1 for k, g in enumerate(d) if len(rt.query(g, predicate="intersects")) == 0)
    else:
        extra = 0
    matched = int(np.count_nonzero((iou >= 0.5) & ~merged))
    return {
        "n_reference": int(len(r)), "n_derived": int(len(d)), "n_derived_touching": len(touched),
        "iou_median": float(np.median(iou)) if len(r) else None, "iou_mean": float(iou.mean()) if len(r) else None,
        "iou_p25": float(np.percentile(iou, 25)) if len(r) else None,
        "matched": matched, "missed": int(missed.sum()), "merged": int(merged.sum()),
        "split": int(np.count_nonzero(big_parts >= 2)), "extra": int(extra),
        "iou": [round(float(v), 4) for v in iou],
    }
