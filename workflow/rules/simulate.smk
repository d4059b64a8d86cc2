rule simulate_scans:
    """Simulates one identity's raw scans and their truth, in the real-scan input layout (results/scans/{identity}/)."""
    input:
        model="results/model/face_model.npz",
    output:
        # one folder: the simulator writes an identity atomically (built beside its place, then
        # renamed), and it is the unit users name to rerun an identity
        directory("results/scans/{identity}"),
    log:
        "logs/simulate_scans/{identity}.log",
    benchmark:
        "benchmarks/simulate_scans/{identity}.tsv"
    wildcard_constraints:
        identity=one_of(SIMULATED_IDENTITIES),
    conda:
        "../../environment.yml"
    threads: 1
    resources:
        mem_mb=mem_request(500, 300),
        runtime=runtime_request(10, 1),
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
    script:
        "../scripts/simulate_scans.py"
