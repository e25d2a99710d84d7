//! (placeholder of the workspace skeleton; filled by its issue)
