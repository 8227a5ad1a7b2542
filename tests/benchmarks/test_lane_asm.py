"""benchmarks/lane_asm.py reads the lane loop out of an assembly listing; run.py's section 4 states its cost per
lane-step beside the limit. Hand-made listings and numbers, no compilation."""

from benchmarks import lane_asm, run

ASM = """\
f:
\tvmovupd\t(%rax), %ymm0
.LBB0_1:
\tvmovupd\t(%rbx), %ymm1
\tvdivpd\t%ymm1, %ymm0, %ymm2
\tvsqrtpd\t%ymm2, %ymm3
\tvmulpd\t%ymm3, %ymm3, %ymm3
\tvaddpd\t%ymm3, %ymm1, %ymm1
\tvmaskmovpd\t%ymm1, %ymm4, 512(%r14,%r8,8)
\tvmaskmovpd\t512(%r14), %ymm4, %ymm5
\tcallq\t*%rax
\taddq\t$8, %r8
\tjne\t.LBB0_1
.LBB0_2:
\tvdivpd\t%ymm1, %ymm0, %ymm2
\tjmp\t.LBB0_2
\tretq
"""


def test_the_innermost_loop_around_the_first_division_is_counted():
    st = lane_asm.loop_stats(ASM)
    assert st == {"vectorised": True, "lanes": 8, "instructions": 10, "vdivpd": 1, "vsqrtpd": 1, "arith": 2,
                  "masked_stores": 1, "calls": 1}  # fmt: skip
    assert lane_asm.loop_stats("f:\n\tvdivsd\t%xmm0, %xmm1, %xmm1\n\tretq\n") == {"vectorised": False}


def test_limit_is_the_divider_or_the_front_end():
    # 15 divisions x 5 + 4 roots x 9 = 111 cycles per 4 lanes = 27.75 per lane; 600 / 6 / 4 = 25 per lane
    lim = lane_asm.limits({"vdivpd": 15, "vsqrtpd": 4, "instructions": 600}, 3.0)
    assert abs(lim["divider_ns"] - 27.75 / 3.0) < 1e-12 and abs(lim["dispatch_ns"] - 25.0 / 3.0) < 1e-12
    assert lim["limit_ns"] == lim["divider_ns"]


def test_section4_states_the_cost_per_lane_step_with_load_and_cpu_time():
    mc = {"rc": 0, "wall_s": 31.0, "cpu_s": 60.0, "load": (0.5, 1.5), "summary": "# t\n\nbody\n",
          "timings": {"draws": 1000, "workers": 2, "T": 50.0, "dt": 1e-4, "runs": 5000, "steps": 2.5e9, "total_s": 30.0,
                      "sweep_s": 25.0, "outputs_s": 1.0, "scheduler": "local"},
          "asm": ([{"scheme": "hosm-lsm", "vectorised": True, "instructions": 600, "vdivpd": 15, "vsqrtpd": 4,
                    "arith": 170, "lanes": 4, "masked_stores": 0, "calls": 0}], 3.0)}  # fmt: skip
    text = "\n".join(run._section4(mc, []))
    assert "**20.0 ns** per core" in text  # 25 s x 2 / 2.5e9
    assert "24.0 ns per lane-step" in text  # 60 s / 2.5e9
    assert "0.50 before the run, 1.50 after" in text
    assert "| hosm-lsm | 4 | 600 | 15 | 4 | 170 | 0 | 0 | 9.2 |" in text  # 27.75 / 3 GHz
