//! The tape-based reverse-mode autodiff engine. (Built by issue 2.)
