"""Smoke test: the evaluation benchmark runs and reports a positive rate for every step."""

from roadsfm.evaluation.bench import benchmark_evaluation


def test_smoke_benchmark_reports_every_rate():
    out = benchmark_evaluation(runs=1)
    rates = {k: v for k, v in out.items() if k.endswith("_per_s")}
    assert len(rates) == 10 and all(v > 0 for v in rates.values())
