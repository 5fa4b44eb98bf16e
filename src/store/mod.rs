//! Durable store (DESIGN §5.4): one trait, SQLite and PostgreSQL implementations.
