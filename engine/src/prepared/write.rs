//! Writing the road network of a prepared scenario.

use crate::error::Result;
use crate::geo::Projection;
use crate::output::write_batch;
use crate::road::RoadNetwork;
use arrow_array::{ArrayRef, Float32Array, Float64Array, Int64Array, RecordBatch, UInt32Array};
use std::path::Path;
use std::sync::Arc;

/// Writes the kept road component as `network_nodes.parquet` and `network_edges.parquet`,
/// and its contraction hierarchy as [`super::HIERARCHY_FILE`].
pub(super) fn write_network(
    dir: &Path,
    network: &RoadNetwork,
    projection: &Projection,
) -> Result<()> {
    let g = network.graph();
    let nodes = RecordBatch::try_from_iter(vec![
        (
            "node",
            Arc::new(UInt32Array::from_iter_values(0..g.node_count() as u32)) as ArrayRef,
        ),
        (
            "source_id",
            Arc::new(Int64Array::from_iter_values(
                g.node_weights().map(|n| n.source_id),
            )) as ArrayRef,
        ),
        (
            "lon",
            Arc::new(Float64Array::from_iter_values(
                g.node_weights().map(|n| projection.to_lonlat(n.pos).0),
            )) as ArrayRef,
        ),
        (
            "lat",
            Arc::new(Float64Array::from_iter_values(
                g.node_weights().map(|n| projection.to_lonlat(n.pos).1),
            )) as ArrayRef,
        ),
    ])
    .expect("equal lengths");
    write_batch(&dir.join("network_nodes.parquet"), &nodes)?;
    use petgraph::visit::EdgeRef;
    let e: Vec<_> = g
        .edge_references()
        .map(|e| {
            (
                e.source().index() as u32,
                e.target().index() as u32,
                *e.weight(),
            )
        })
        .collect();
    let edges = RecordBatch::try_from_iter(vec![
        (
            "from",
            Arc::new(UInt32Array::from_iter_values(e.iter().map(|x| x.0))) as ArrayRef,
        ),
        (
            "to",
            Arc::new(UInt32Array::from_iter_values(e.iter().map(|x| x.1))) as ArrayRef,
        ),
        (
            "length_m",
            Arc::new(Float32Array::from_iter_values(
                e.iter().map(|x| x.2.length_m),
            )) as ArrayRef,
        ),
        (
            "time_s",
            Arc::new(Float32Array::from_iter_values(e.iter().map(|x| x.2.time_s))) as ArrayRef,
        ),
    ])
    .expect("equal lengths");
    write_batch(&dir.join("network_edges.parquet"), &edges)?;
    network.write_hierarchy(&dir.join(super::HIERARCHY_FILE))
}
