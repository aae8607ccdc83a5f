"""uavmj benchmarks: throughput and cost figures, printed side by side with a baseline."""
