"""The paper's comparison as one command (methods x envs x demos x seeds); see `lerobot_casil.bench.benchmark`.

    .venv/bin/python benchmarks/benchmark.py --preset quick
    .venv/bin/python benchmarks/benchmark.py --methods casil bc --envs kitchen --demos 20 100 --seeds 3 --steps 3000
"""

from lerobot_casil.bench.benchmark import main

if __name__ == "__main__":
    main()
