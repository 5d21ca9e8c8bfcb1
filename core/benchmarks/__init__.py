"""The bench wing: what `regime bench ...` measures, apart from what runs a matrix.

- `speed`: detector latency, training throughput, small real runs, sweeps, adaptation;
- `cost`: projected and measured cost of a matrix (`bench cost`, `bench matrix`);
- `diagnose`: why a detector detects what it does (`bench diagnose`);
- `store`: what a matrix's results weigh in the db (`bench store`);
- `observability`: what a domain lets any detector see (`bench observability`).
"""
