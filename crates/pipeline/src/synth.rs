//! synthetic scans (in progress)
