"""Batch fits sharded over 4 (forced) CPU devices equal fitting each reference alone."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax, numpy as np
    from pathlib import Path
    from asphaltfit._src.config import document as config_lib
    from asphaltfit._src.fit.batch import run_batch_fit
    from asphaltfit._src.fit.step import make_fit
    from asphaltfit._src.references.fingerprint import write_fingerprint
    from asphaltfit._src.runtime.compile_cache import enable_compilation_cache
    from asphaltfit._src.stats.statistics import image_stats
    from asphaltfit._src.texture.pipeline import texture_height

    tmp = Path(sys.argv[1])
    enable_compilation_cache()  # the suite's cache (ASPHALTFIT_CACHE_DIR, set by conftest.py)
    assert len(jax.devices()) == 4, jax.devices()
    octs = [("3d", 1 / 16, 0.37), ("2d", 1 / 32, 0.0), ("2d", 1 / 8, 0.0)]
    def doc(amps):
        return {"texture": {"size": 64},
                "octaves": [{"kind": k, "frequency": f, "amplitude": a, "z": z, "periodic": True}
                            for (k, f, z), a in zip(octs, amps)],
                "fit": {"steps": 15, "size": 64, "learning_rate": 0.02, "free": ["amplitudes"],
                        "targets": [{"reference": "x.json", "kind": "height",
                                     "weights": {"band_power_db": 1.0, "quantiles": 20.0}}]}}
    refs = []
    for i, amps in enumerate([(1.0, 0.5, 0.2), (0.3, 1.0, 0.1), (1.0, 0.1, 0.6), (0.6, 0.3, 0.9), (0.2, 0.2, 1.0)]):
        cfg = config_lib.parse_config(doc(amps), path=tmp / "t.toml")
        h = texture_height(cfg, 64)
        st = image_stats(h, kind="height", which=("band_power_db", "quantiles"))
        fp = {"format": "asphaltfit-fingerprint", "version": 1, "kind": "height", "source": f"r{i}",
              "licence": "CC0 1.0", "author": "test", "material": "synthetic", "image_size": [64, 64],
              "window": False, "stats": {"64": {k: [float(x) for x in v] for k, v in st.items()}}}
        write_fingerprint(tmp / f"r{i}.json", fp)
        refs.append(tmp / f"r{i}.json")
    start = config_lib.parse_config(doc((1.0, 1.0, 1.0)), path=tmp / "t.toml")
    res = run_batch_fit(start, refs, tmp / "out", progress=False)
    leaf = res["states"].params["log_amp"]
    shard_devices = sorted(s.device.id for s in leaf.addressable_shards)
    shard_shapes = [s.data.shape for s in leaf.addressable_shards]
    batched = [np.asarray(v) for v in np.asarray(jax.device_get(leaf))[:5]]
    alone = []
    for r in refs:
        fit = make_fit(start, reference=str(r))
        s = fit.init()
        for _ in range(15):
            s, m = fit.step(s)
        alone.append(np.asarray(s.params["log_amp"]))
    print(json.dumps({"devices": shard_devices, "shapes": [list(x) for x in shard_shapes],
                      "spec": str(leaf.sharding.spec),
                      "maxdiff": float(max(np.abs(a - b).max() for a, b in zip(batched, alone))),
                      "moved": float(max(np.abs(a - batched[0]).max() for a in batched[1:])),
                      "written": sorted(p.name for p in (tmp / "out").iterdir())}))
    """
)


# Gentle steps (learning rate 0.02, 15 steps): vmapped kernels fuse differently, so float32 rounding differs
# at ~1e-7, and Adam at a large constant rate amplifies that near an optimum (25 steps at 0.1 drifted
# 2.5e-2 apart); the comparison is of the same steps, not of the optimizer's chaos.
def test_sharded_batch_equals_fitting_each_alone(tmp_path):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    cmd = [sys.executable, "-c", SCRIPT, str(tmp_path)]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["devices"] == [0, 1, 2, 3]  # the batch is split over all four devices
    assert out["shapes"] == [[2, 3]] * 4  # 5 references padded to 8, two per device
    assert "batch" in out["spec"]
    assert out["maxdiff"] < 1e-4  # float32: the same steps as fitting each reference alone
    assert out["moved"] > 0.05  # and the references really differ
    assert out["written"] == ["r0", "r1", "r2", "r3", "r4"]
