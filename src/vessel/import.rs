//! # Import of a user's vessel surface (STL, VTP) — placeholder, filled below.
