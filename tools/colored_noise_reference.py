"""Golden values for src/init/colored_noise.rs from the `colorednoise` package itself.

`pip install numpy colorednoise; python3 tools/colored_noise_reference.py`. The package's normal
generator is replaced by a fixed sequence (first call: z_k = sin(1.3 k + 0.2), second call:
z_k = cos(0.7 k + 0.1), each times the package's `scale`), so the Rust port can be fed the same
numbers and compared value by value.
"""
import numpy as np
import colorednoise

calls = []


def fake(_random_state):
    def normal(scale, size):
        k = np.arange(size[-1])
        z = np.sin(1.3 * k + 0.2) if not calls else np.cos(0.7 * k + 0.1)
        calls.append(1)
        return scale * z
    return normal


colorednoise._get_normal_distribution = fake

for n, beta, fmin in [(8, 1.0, 0.0), (7, 2.0, 0.2), (250, 1.0, 0.0), (251, 0.5, 0.05)]:
    calls.clear()
    y = colorednoise.powerlaw_psd_gaussian(beta, n, fmin=fmin)
    pick = y if n < 20 else y[[0, 1, 2, 100, 124, 125, n - 1]]
    print(f"// n = {n}, beta = {beta}, fmin = {fmin}")
    print("[" + ", ".join(repr(float(v)) for v in pick) + "]")
