"""The structured stack, the one both backends use by default: the OCP (8) as stage functions of
pacgen.stages (C generated once, called at every stage: stage_code), solved stage by stage by the
hand-written QP core ``c_runtime/pacgen_qp.h`` (stage_qp: what both controllers share). The nlp
backend's stage SQP (stage_sqp) and the rti backend's Riccati real-time iteration (riccati_rti) are
its two controllers; their code does not grow with N, and their workspaces hold every mutable byte.
"""
