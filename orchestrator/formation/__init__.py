"""The formation: scenarios, the graph, the formation as a system structure, its monitor, the same maths without FMI."""
