"""The generic master: simulators, functions, system structures, the fixed-step algorithm, the execution, observers, OSP-IS files. Knows FMI, never what the variables mean."""
