//! expectd's pure core: dense networks and their training (`net`), and the expectation model
//! with its one step function (`filter`). No I/O, no async, no serialisation, no clocks: the
//! application crate reads and writes files, serves HTTP and draws progress bars around it.

pub mod filter;
pub mod net;
