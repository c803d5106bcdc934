//! The durable job queue and the model store, on SQLite (filled by the queue issue).
