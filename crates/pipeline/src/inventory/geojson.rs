//! The inventory as GeoJSON: one Feature per instance, its footprint (the upright box's
//! horizontal rectangle, counter-clockwise, closed) as a Polygon in the scan's x, y, and its
//! id, class, points, height range, dimensions, station, side and pier line as properties.
//!
//! RFC 7946 GeoJSON is longitude/latitude on WGS 84; a bridge scan is in a projected or a
//! local system, and reprojecting needs a geodesy library bridgeseg does not carry. So the
//! coordinates are the scan's own, and when the scan declared an EPSG code the collection
//! names it in the (pre-RFC, 2008) `crs` member, `urn:ogc:def:crs:EPSG::n`, which QGIS and
//! GDAL read; without one there is no `crs` member and the coordinates are local.

use serde_json::{json, Value};

use super::Inventory;

/// The GeoJSON FeatureCollection of `inv`.
pub fn write(inv: &Inventory) -> Value {
    let features: Vec<Value> = inv
        .instances
        .iter()
        .map(|i| {
            let b = &i.obb;
            let (c, a, w) = (b.center, b.axes[0], b.axes[1]);
            let (hl, hw) = (b.extents[0] / 2.0, b.extents[1] / 2.0);
            let corner = |sl: f64, sw: f64| [c[0] + a[0] * hl * sl + w[0] * hw * sw, c[1] + a[1] * hl * sl + w[1] * hw * sw];
            let mut ring = vec![corner(-1.0, -1.0), corner(1.0, -1.0), corner(1.0, 1.0), corner(-1.0, 1.0)];
            // Counter-clockwise (RFC 7946 3.1.6): positive signed area.
            let area: f64 = (0..4).map(|k| ring[k][0] * ring[(k + 1) % 4][1] - ring[(k + 1) % 4][0] * ring[k][1]).sum();
            if area < 0.0 {
                ring.reverse();
            }
            ring.push(ring[0]);
            json!({
                "type": "Feature",
                "id": i.id,
                "geometry": {"type": "Polygon", "coordinates": [ring]},
                "properties": {
                    "id": i.id,
                    "class": i.class,
                    "points": i.points,
                    "z_min": b.center[2] - b.extents[2] / 2.0,
                    "z_max": b.center[2] + b.extents[2] / 2.0,
                    "length": i.dimensions.length,
                    "width": i.dimensions.width,
                    "height": i.dimensions.height,
                    "station_from": i.station[0],
                    "station_to": i.station[1],
                    "side": i.side,
                    "pier_line": i.group,
                },
            })
        })
        .collect();
    let mut fc = json!({"type": "FeatureCollection", "features": features});
    if let Some(e) = inv.crs.as_ref().and_then(|c| c.epsg) {
        fc["crs"] = json!({"type": "name", "properties": {"name": format!("urn:ogc:def:crs:EPSG::{e}")}});
    }
    fc
}
