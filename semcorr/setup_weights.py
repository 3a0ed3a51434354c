"""``python -m semcorr.setup_weights``: make sure the offline default backbone is ready to use.

Building it once converts and caches its weights (see the backbone's docs); later runs only verify.
"""

from __future__ import annotations

import sys
import time

from semcorr.defaults import DEFAULT_BACKBONE


def main(argv: list[str] | None = None) -> int:
    from semcorr.registry import PluginError, create_backbone

    t0 = time.perf_counter()
    try:
        backbone = create_backbone(DEFAULT_BACKBONE)
    except (PluginError, OSError, ValueError, RuntimeError) as exc:
        print(f"semcorr: the offline backbone {DEFAULT_BACKBONE!r} is not usable: {exc}", file=sys.stderr)
        return 1
    print(
        f"[semcorr setup] backbone {DEFAULT_BACKBONE} ready "
        f"(C={backbone.feature_dim}, stride {backbone.stride}px, {time.perf_counter() - t0:.1f} s)",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
