"""Datasets and their evaluation: BOP reading and writing, metrics, the synthetic benchmark generator.

``bop`` reads datasets in the BOP layout and reads/writes BOP results CSVs; ``metrics`` holds
ADD(-S), MSSD, MSPD, VSD and table-frame errors; ``evaluate`` matches results to ground truth
over a dataset; ``synth`` renders synthetic tabletop scenes and writes them as a BOP dataset.

May import: ``errors``, ``geometry`` and ``scene``.
"""
