"""Loop-closure candidates: database behaviour, and the fallback descriptor on real revisits."""

import cv2
import numpy as np
import pytest

from sequences.trajectory import read_tum_trajectory
from vo.loop_closure import LoopClosureConfig, LoopClosureDetector, thumbnail_descriptor


def unit(v):
    v = np.asarray(v, np.float32)
    return v / np.linalg.norm(v)


def test_query_excludes_recent_keyframes_and_ranks_by_cosine():
    det = LoopClosureDetector(LoopClosureConfig(min_gap_keyframes=3, similarity_threshold=0.5, top_k=2, min_candidate_separation=1))
    rng = np.random.default_rng(0)
    target = unit(rng.normal(size=32))
    for k in range(10):
        det.add(k, unit(rng.normal(size=32)))
    det.add(10, target)  # recent: must not be proposed for keyframe 12
    det.add(11, unit(target + 0.01 * rng.normal(size=32)))
    det.add(12, unit(rng.normal(size=32)))
    assert det.query(target, 12) == []
    # make an old keyframe look like the target: it is proposed, with its cosine similarity
    det2 = LoopClosureDetector(det.cfg)
    for k in range(10):
        det2.add(k, unit(target + (0.05 if k == 2 else 0.15 if k == 6 else 5.0) * rng.normal(size=32)))
    out = det2.query(target, 20)
    assert [kf for kf, _ in out] == [2, 6]
    ids, sims = det2.similarities(target)
    assert out[0][1] == pytest.approx(float(sims[list(ids).index(2)]), abs=1e-6)
    assert out[0][1] > out[1][1] >= 0.5


def test_threshold_top_k_and_candidate_separation():
    cfg = LoopClosureConfig(min_gap_keyframes=0, min_gap_seconds=0, similarity_threshold=0.9, top_k=2, min_candidate_separation=3)
    det = LoopClosureDetector(cfg)
    q = unit(np.r_[1.0, np.zeros(7)])
    # keyframes 0, 1, 2 are near-duplicates of the query, 5 a bit less, the rest unrelated
    sims = {0: 0.99, 1: 0.995, 2: 0.98, 5: 0.95}
    for k in range(10):
        s = sims.get(k, 0.1)
        det.add(k, unit(np.r_[s, np.sqrt(1 - s**2), np.zeros(6)]))
    out = det.query(q, 100)
    assert [kf for kf, _ in out] == [1, 5]  # 0 and 2 are suppressed next to 1; the rest below threshold
    cfg.top_k = 1
    assert [kf for kf, _ in det.query(q, 100)] == [1]


def test_a_candidate_must_be_as_similar_as_the_query_s_own_last_keyframes():
    """ORB-SLAM's relative test (``neighbour_keyframes``): where every view looks alike (old
    keyframes 0.8 similar, the last three 0.85-0.9), the absolute threshold alone proposes old
    keyframes; with the test only a revisit more similar than the neighbours (0.95) is proposed."""

    def desc(s):
        return unit(np.r_[s, np.sqrt(1 - s**2), np.zeros(6)])

    q = unit(np.r_[1.0, np.zeros(7)])
    sims = [0.8] * 12 + [0.9, 0.85, 0.9]
    base = dict(min_gap_keyframes=3, min_gap_seconds=0, similarity_threshold=0.6, top_k=3, min_candidate_separation=1)
    for n_neighbours, expected in ((0, [0, 1, 2]), (3, [])):
        det = LoopClosureDetector(LoopClosureConfig(neighbour_keyframes=n_neighbours, **base))
        for k, s in enumerate(sims):
            det.add(k, desc(s))
        assert [kf for kf, _ in det.query(q, 15)] == expected
    sims[5] = 0.95  # a real revisit stands out from the neighbours
    det = LoopClosureDetector(LoopClosureConfig(neighbour_keyframes=3, **base))
    for k, s in enumerate(sims):
        det.add(k, desc(s))
    assert [kf for kf, _ in det.query(q, 15)] == [5]
    with pytest.raises(ValueError, match="neighbour_keyframes"):
        LoopClosureDetector(LoopClosureConfig(neighbour_keyframes=-1))


def test_time_gap_excludes_candidates_close_in_time():
    det = LoopClosureDetector(LoopClosureConfig(min_gap_keyframes=0, min_gap_seconds=2.0, similarity_threshold=0.0))
    d = unit(np.ones(4))
    det.add(0, d, timestamp=0.0)
    det.add(1, d, timestamp=9.0)
    assert [kf for kf, _ in det.query(d, 5, timestamp=10.0)] == [0]


def test_bad_descriptors_are_rejected_with_a_clear_error():
    det = LoopClosureDetector()
    det.add(0, unit(np.ones(8)))
    with pytest.raises(ValueError, match="8"):
        det.add(1, unit(np.ones(5)))
    with pytest.raises(ValueError, match="already"):
        det.add(0, unit(np.ones(8)))
    with pytest.raises(ValueError, match="zeros"):
        det.add(2, np.zeros(8))
    with pytest.raises(ValueError, match="finite"):
        det.query(np.full(8, np.nan), 3)


def test_database_grows_past_its_initial_capacity():
    det = LoopClosureDetector(LoopClosureConfig(min_gap_keyframes=0, similarity_threshold=0.99, top_k=1))
    rng = np.random.default_rng(1)
    descs = [unit(rng.normal(size=16)) for _ in range(200)]
    for k, d in enumerate(descs):
        det.add(k, d)
    assert len(det) == 200 and det.dim == 16
    assert det.query(descs[150], 1000) == [(150, pytest.approx(1.0, abs=1e-5))]


def test_thumbnail_descriptor_shape_and_invariances():
    rng = np.random.default_rng(2)
    img = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    d = thumbnail_descriptor(img)
    assert d.dtype == np.float32 and d.ndim == 1
    assert np.linalg.norm(d) == pytest.approx(1.0, abs=1e-5)
    np.testing.assert_allclose(thumbnail_descriptor(img.astype(np.float32) / 255), d, atol=0.02)
    with pytest.raises(ValueError, match="RGB"):
        thumbnail_descriptor(img[..., 0])


@pytest.fixture(scope="module")
def kitchen(shared_data):
    root = shared_data / "7scenes_redkitchen_0-499"
    gt = read_tum_trajectory(root / "groundtruth.txt")
    names = [l.split()[1] for l in (root / "rgb.txt").read_text().splitlines() if l.strip() and not l.startswith("#")]
    assert len(names) == len(gt)
    descs = np.stack([thumbnail_descriptor(cv2.imread(str(root / n))[:, :, ::-1]) for n in names])
    p = gt.positions
    z = gt.T_world_cam[:, :3, 2]  # viewing directions
    dist = np.linalg.norm(p[:, None] - p[None], axis=-1)
    angle = np.degrees(np.arccos(np.clip(z @ z.T, -1, 1)))
    return gt.timestamps, descs, dist, angle


def test_fallback_descriptor_ranks_same_place_above_distant_on_7scenes(kitchen):
    t, descs, dist, angle = kitchen
    n = len(t)
    same = (dist < 0.3) & (angle < 30)  # "same place"
    far = (dist > 1.0) | (angle > 60)
    apart = np.abs(np.arange(n)[:, None] - np.arange(n)[None]) >= 30  # 1 s apart: a real revisit
    S = descs @ descs.T
    pos, neg = S[same & apart], S[far & apart]
    # pairwise ranking (ROC AUC): a same-place pair beats a distant pair this often
    ranks = np.argsort(np.argsort(np.r_[pos, neg])) + 1
    auc = (ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg))
    assert len(pos) > 1000 and auc > 0.9

    # top-1 candidate precision through the detector, as the VO loop would query it
    # (every frame is a "keyframe" here, so the relative test against the last ones is off)
    det = LoopClosureDetector(LoopClosureConfig(min_gap_keyframes=30, min_gap_seconds=1.0, similarity_threshold=-1.0, top_k=1,
                                                neighbour_keyframes=0))
    hits, chance = [], []
    for k in range(n):
        if k > 30 and (same[k, : k - 30]).any():
            (cand, _), = det.query(descs[k], k, timestamp=t[k])
            hits.append(same[k, cand])
            chance.append(same[k, : k - 30].mean())
        det.add(k, descs[k], timestamp=t[k])
    precision = float(np.mean(hits))
    assert len(hits) > 300
    assert precision > 0.7 and precision > 3 * float(np.mean(chance))


def test_candidates_are_verified_only_when_the_previous_query_had_one_nearby():
    """ORB-SLAM's temporal consistency (``consistent_queries``): a revisit that persists over
    consecutive keyframes passes from its second keyframe on; a one-off resemblance never does."""
    from vo.loop_closure import CandidateConsistency, LoopClosureConfig

    f = CandidateConsistency(LoopClosureConfig(consistent_queries=1, consistency_window=2))
    assert f.filter([(5, 0.9)]) == []  # nothing before it
    assert f.filter([(6, 0.8), (40, 0.7)]) == [(6, 0.8)]  # 6 is within 2 of 5; 40 is new
    assert f.filter([(20, 0.9)]) == []  # far from 6 and 40
    assert f.filter([(9, 0.9)]) == []  # the history is the last query only: 20
    two = CandidateConsistency(LoopClosureConfig(consistent_queries=2, consistency_window=2))
    assert [two.filter([(k, 0.9)]) for k in (10, 11, 12, 30)] == [[], [], [(12, 0.9)], []]
    off = CandidateConsistency(LoopClosureConfig(consistent_queries=0))
    assert off.filter([(3, 0.5)]) == [(3, 0.5)]
    with pytest.raises(ValueError, match="consistent_queries"):
        CandidateConsistency(LoopClosureConfig(consistent_queries=-1))
