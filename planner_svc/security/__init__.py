"""A secure deployment: certificates (:mod:`.pki`), zenoh configs with mutual TLS and a
default-deny access list (:mod:`.configs`), and the ``planner-svc security`` command (:mod:`.cli`).

Not part of the planning core: it only writes files that zenoh reads.
"""
