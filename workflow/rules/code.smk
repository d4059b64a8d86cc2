# The code inputs of the rules: one stamp per workflow script (stage_code in common.smk).


rule code_stamp:
    """The sha256 of a workflow script and its import closure: the code input of its rule's jobs."""
    input:
        lambda wildcards: code_closure(wildcards.script),
    output:
        "results/code/{script}.sha256",
    log:
        "logs/code_stamp/{script}.log",
    wildcard_constraints:
        script=r"[a-z_]+",
    localrule: True
    run:
        write_code_stamp(input, output[0], log[0])
