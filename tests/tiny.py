"""The tiny sweep spec the shell's tests share (adversarial inputs, signals, a full disk, quiet
runs): 2 x 2 ARC rollouts of 0.1 s on the circle, with one heatmap (TINY_SPEC) or none
(TINY_SPEC_NO_MAP)."""
import textwrap

TINY_SPEC_NO_MAP = textwrap.dedent("""
    [sweep]
    T = 0.1
    dt = 1e-3
    [fixed]
    t_s = 0.05
    [grid]
    k_a = [1.0, 2.0]
    k_b = [0.1, 0.2]
""")
TINY_SPEC = TINY_SPEC_NO_MAP + textwrap.dedent("""\
    [[heatmap]]
    x = "k_a"
    y = "k_b"
    metric = "e_rms"
    name = "map"
""")
