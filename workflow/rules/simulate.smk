include: "inputs/simulate.smk"


rule simulate_scans:
    """Simulates one identity's raw scans and their truth, in the real-scan input layout (scans/{identity}/)."""
    input:
        model=layout.MODEL,
    output:
        # one folder: the simulator writes an identity atomically (built beside its place, then
        # renamed), and it is the unit users name to rerun an identity
        directory(layout.scan_folder(layout.IDENTITY)),
    log:
        "logs/simulate_scans/{identity}.log",
    benchmark:
        "benchmarks/simulate_scans/{identity}.tsv"
    params:
        code=code_hash("simulate_scans"),
        seed=config["seed"],
        index=identity_index,
        expressions=identity_posed,
        texture_size=config["scans"]["texture_size"],
        scan_texel_ratio=config["scans"]["scan_texel_ratio"],
        mesh_format=config["scans"]["mesh_format"],
        landmarks=config["scans"]["landmarks"],
        subdivisions=config["scans"]["subdivisions"],
    wildcard_constraints:
        identity=one_of(SIMULATED_IDENTITIES),
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(500, 300),
        runtime=runtime_request(10, 1),
    script:
        "../scripts/simulate_scans.py"
