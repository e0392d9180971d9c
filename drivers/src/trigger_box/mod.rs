//! Serial camera trigger box (being written).
