"""Shared vocabulary of mocap: errors, status codes, names, and the types that pass between stages.

Everything else imports from here; this package imports nothing else of mocap.
"""
