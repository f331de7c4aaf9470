"""Persistence: SQLAlchemy models, engine, migrations runner."""
