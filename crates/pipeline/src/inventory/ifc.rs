//! The inventory as IFC 4.3 (schema `IFC4X3_ADD2`, STEP physical file, ISO 10303-21).
//!
//! Spatial structure: IfcProject > IfcSite > IfcBridge (`SUSPENSION` when the scan has
//! suspenders, else `CABLE_STAYED` when it has towers or cables, else `GIRDER`) > IfcBridgePart: one `PIER` part per pier line (its columns and
//! caps), one `PYLON` part per tower, and one `DECK` part (spans, parapets, cables,
//! suspenders, lights: the superstructure). Elements, choosing IFC 4.3's bridge types:
//!
//! | class | entity | predefined type |
//! |---|---|---|
//! | pier (a column of a pier line) | IfcColumn | PIERSTEM |
//! | pier_cap | IfcBeam | PIERCAP |
//! | deck (a span) | IfcSlab | USERDEFINED, ObjectType `DECK_SPAN` (IfcSlabTypeEnum has no deck) |
//! | parapet | IfcRailing | GUARDRAIL |
//! | tower | IfcColumn | USERDEFINED, ObjectType `PYLON`, in its PYLON part |
//! | cable | IfcMember | SUSPENSION_CABLE with suspenders in the scan, else STAY_CABLE |
//! | suspender | IfcMember | SUSPENDER |
//! | light | IfcLamp | NOTDEFINED |
//!
//! Each element's geometry is its upright box, an IfcExtrudedAreaSolid of an
//! IfcRectangleProfileDef (length x width) swept up by its height, placed at the box's bottom
//! centre with the box's length axis as the placement's x axis; its dimensions and point
//! count are an IfcElementQuantity (`Qto_bridgeseg`: Length, Width, Height, PointCount); its
//! id is its Name and Tag. Coordinates: when the scan declared a coordinate system, the
//! model is in the scan's local frame (world minus the scan's origin, so numbers stay small)
//! and an IfcMapConversion from the model context to an IfcProjectedCRS (`EPSG:n` when the
//! WKT names one, else the WKT's own name) gives the origin as eastings, northings and
//! orthogonal height; without one, placements are the scan's own coordinates.
//! GlobalIds are derived from the name, the instance ids and their point counts, so the same
//! inventory under the same name gives the same file (pass a unique name, e.g. the job id).

use std::fmt::Write as _;

use super::{Instance, Inventory};
use crate::geometry::DVec3;

/// Entity, predefined type and object type of a class's elements (`suspended`: the bridge has
/// suspenders, so its cables are main cables, not stays).
fn entity(class: &str, suspended: bool) -> Option<(&'static str, &'static str, Option<&'static str>)> {
    Some(match class {
        "cable" if !suspended => ("IFCMEMBER", "STAY_CABLE", None),
        "pier" => ("IFCCOLUMN", "PIERSTEM", None),
        "pier_cap" => ("IFCBEAM", "PIERCAP", None),
        "deck" => ("IFCSLAB", "USERDEFINED", Some("DECK_SPAN")),
        "parapet" => ("IFCRAILING", "GUARDRAIL", None),
        "tower" => ("IFCCOLUMN", "USERDEFINED", Some("PYLON")),
        "cable" => ("IFCMEMBER", "SUSPENSION_CABLE", None),
        "suspender" => ("IFCMEMBER", "SUSPENDER", None),
        "light" => ("IFCLAMP", "NOTDEFINED", None),
        _ => return None,
    })
}

/// A STEP real: always with a decimal point.
fn r(x: f64) -> String {
    let s = format!("{x:.6}");
    if s.contains('.') {
        s
    } else {
        format!("{s}.")
    }
}

/// A STEP string: ASCII only (others become `_`), quotes doubled, backslashes escaped.
fn s(text: &str) -> String {
    let t: String = text.chars().map(|c| if c.is_ascii() && !c.is_ascii_control() { c } else { '_' }).collect();
    format!("'{}'", t.replace('\\', "\\\\").replace('\'', "''"))
}

/// An IFC GlobalId (22 characters of IFC's base-64 alphabet) from a hash of `key`.
fn guid(key: &str) -> String {
    const ALPHABET: &[u8; 64] = b"0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz_$";
    // FNV-1a then two splitmix64 rounds: 128 well-mixed bits.
    let mut h: u64 = 0xcbf29ce484222325;
    for b in key.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    let mix = |mut z: u64| {
        z = z.wrapping_add(0x9e3779b97f4a7c15);
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58476d1ce4e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d049bb133111eb);
        z ^ (z >> 31)
    };
    let v = ((mix(h) as u128) << 64) | mix(h ^ 0x5555_5555_5555_5555) as u128;
    // 2 bits, then 21 groups of 6.
    let mut out = String::with_capacity(22);
    out.push(ALPHABET[(v >> 126) as usize] as char);
    for k in (0..21).rev() {
        out.push(ALPHABET[((v >> (6 * k)) & 63) as usize] as char);
    }
    out
}

/// STEP entity writer: numbered lines.
struct Step {
    body: String,
    next: usize,
}

impl Step {
    fn add(&mut self, entity: String) -> usize {
        let id = self.next;
        self.next += 1;
        let _ = writeln!(self.body, "#{id}={entity};");
        id
    }
    fn point(&mut self, p: DVec3) -> usize {
        self.add(format!("IFCCARTESIANPOINT(({},{},{}))", r(p.x), r(p.y), r(p.z)))
    }
    fn dir(&mut self, d: DVec3) -> usize {
        self.add(format!("IFCDIRECTION(({},{},{}))", r(d.x), r(d.y), r(d.z)))
    }
    fn placement(&mut self, relative_to: Option<usize>, at: DVec3, z: DVec3, x: DVec3) -> usize {
        let (p, dz, dx) = (self.point(at), self.dir(z), self.dir(x));
        let a = self.add(format!("IFCAXIS2PLACEMENT3D(#{p},#{dz},#{dx})"));
        let rel = relative_to.map_or("$".to_string(), |r| format!("#{r}"));
        self.add(format!("IFCLOCALPLACEMENT({rel},#{a})"))
    }
}

/// The IFC file of `inv` (`name` names the project and the bridge).
pub fn write(inv: &Inventory, name: &str, origin: DVec3) -> String {
    let mut st = Step { body: String::new(), next: 1 };
    // Local frame when a CRS is known (with a map conversion), else the scan's coordinates.
    let local = inv.crs.is_some();
    let shift = if local { origin } else { DVec3::ZERO };
    let o = st.point(DVec3::ZERO);
    let (z, x) = (st.dir(DVec3::Z), st.dir(DVec3::X));
    let world = st.add(format!("IFCAXIS2PLACEMENT3D(#{o},#{z},#{x})"));
    let ctx = st.add(format!("IFCGEOMETRICREPRESENTATIONCONTEXT($,'Model',3,1.E-05,#{world},$)"));
    let body = st.add(format!("IFCGEOMETRICREPRESENTATIONSUBCONTEXT('Body','Model',*,*,*,*,#{ctx},$,.MODEL_VIEW.,$)"));
    let c2 = st.add("IFCCARTESIANPOINT((0.,0.))".into());
    let profile_origin = st.add(format!("IFCAXIS2PLACEMENT2D(#{c2},$)"));
    let shared = Shared { identity: world, z, body, profile_origin };
    let units: Vec<usize> = [".LENGTHUNIT.,$,.METRE.", ".AREAUNIT.,$,.SQUARE_METRE.", ".VOLUMEUNIT.,$,.CUBIC_METRE.", ".PLANEANGLEUNIT.,$,.RADIAN."]
        .iter()
        .map(|u| st.add(format!("IFCSIUNIT(*,{u})")))
        .collect();
    let ua = st.add(format!("IFCUNITASSIGNMENT(({}))", units.iter().map(|u| format!("#{u}")).collect::<Vec<_>>().join(",")));
    let project = st.add(format!("IFCPROJECT('{}',$,{},'bridgeseg component inventory',$,$,$,(#{ctx}),#{ua})", guid(&format!("project {name}")), s(name)));
    if let Some(crs) = &inv.crs {
        let crs_name = match (crs.epsg, &crs.wkt) {
            (Some(e), _) => format!("EPSG:{e}"),
            (None, Some(w)) => w.split('"').nth(1).unwrap_or("unnamed").to_string(),
            (None, None) => "GeoTIFF keys of the input".to_string(),
        };
        let pcrs = st.add(format!("IFCPROJECTEDCRS({},'the scan''s coordinate system',$,$,$,$,$)", s(&crs_name)));
        st.add(format!("IFCMAPCONVERSION(#{ctx},#{pcrs},{},{},{},1.,0.,1.)", r(origin.x), r(origin.y), r(origin.z)));
    }
    let site_pl = st.add(format!("IFCLOCALPLACEMENT($,#{world})"));
    let site = st.add(format!("IFCSITE('{}',$,'Site',$,$,#{site_pl},$,$,.ELEMENT.,$,$,$,$,$)", guid(&format!("site {name}"))));
    let bridge_pl = st.add(format!("IFCLOCALPLACEMENT(#{site_pl},#{world})"));
    let suspended = inv.instances.iter().any(|i| i.class == "suspender");
    let stayed = inv.instances.iter().any(|i| i.class == "tower" || i.class == "cable");
    let bridge = st.add(format!(
        "IFCBRIDGE('{}',$,{},$,$,#{bridge_pl},$,$,.ELEMENT.,.{}.)",
        guid(&format!("bridge {name}")),
        s(name),
        if suspended {
            "SUSPENSION"
        } else if stayed {
            "CABLE_STAYED"
        } else {
            "GIRDER"
        }
    ));
    st.add(format!("IFCRELAGGREGATES('{}',$,$,$,#{project},(#{site}))", guid(&format!("agg project {name}"))));
    st.add(format!("IFCRELAGGREGATES('{}',$,$,$,#{site},(#{bridge}))", guid(&format!("agg site {name}"))));

    // Parts and their members.
    let mut parts: Vec<(String, &'static str, Vec<&Instance>)> = Vec::new();
    for line in &inv.pier_lines {
        let members = inv.instances.iter().filter(|i| i.group.as_deref() == Some(line.id.as_str())).collect();
        parts.push((line.id.clone(), "PIER", members));
    }
    for t in inv.instances.iter().filter(|i| i.class == "tower") {
        parts.push((t.id.clone(), "PYLON", vec![t]));
    }
    let deck: Vec<&Instance> = inv.instances.iter().filter(|i| i.group.is_none() && i.class != "tower" && entity(&i.class, suspended).is_some()).collect();
    if !deck.is_empty() {
        parts.push(("Deck".to_string(), "DECK", deck));
    }
    let mut part_ids = Vec::new();
    for (pname, ptype, members) in &parts {
        let pl = st.add(format!("IFCLOCALPLACEMENT(#{bridge_pl},#{world})"));
        let part = st.add(format!("IFCBRIDGEPART('{}',$,{},$,$,#{pl},$,$,.ELEMENT.,.NOTDEFINED.,.{ptype}.)", guid(&format!("part {name} {pname}")), s(pname)));
        part_ids.push(part);
        let mut elems = Vec::new();
        for inst in members {
            let Some(e) = element(&mut st, name, inst, suspended, pl, &shared, shift) else { continue };
            elems.push(e);
        }
        if !elems.is_empty() {
            let list = elems.iter().map(|e| format!("#{e}")).collect::<Vec<_>>().join(",");
            st.add(format!("IFCRELCONTAINEDINSPATIALSTRUCTURE('{}',$,$,$,({list}),#{part})", guid(&format!("contained {name} {pname}"))));
        }
    }
    if !part_ids.is_empty() {
        let list = part_ids.iter().map(|e| format!("#{e}")).collect::<Vec<_>>().join(",");
        st.add(format!("IFCRELAGGREGATES('{}',$,$,$,#{bridge},({list}))", guid(&format!("agg bridge {name}"))));
    }
    let mut out = String::new();
    out.push_str("ISO-10303-21;\nHEADER;\n");
    out.push_str("FILE_DESCRIPTION(('ViewDefinition [ReferenceView]'),'2;1');\n");
    let _ = writeln!(out, "FILE_NAME({},'',(''),(''),'bridgeseg {}','bridgeseg','');", s(&format!("{name}.ifc")), env!("CARGO_PKG_VERSION"));
    out.push_str("FILE_SCHEMA(('IFC4X3_ADD2'));\nENDSEC;\nDATA;\n");
    out.push_str(&st.body);
    out.push_str("ENDSEC;\nEND-ISO-10303-21;\n");
    out
}

/// Entities every element's geometry refers to, written once.
struct Shared {
    /// The identity placement (origin, +z, +x).
    identity: usize,
    /// The +z direction (the extrusion direction).
    z: usize,
    /// The Body representation context.
    body: usize,
    /// The identity 2D placement of a profile.
    profile_origin: usize,
}

/// Thinnest box side written: IFC profile and extrusion sizes must be positive.
const MIN_SIZE_M: f64 = 0.001;

/// One element with its box and quantities; `None` for a class with no IFC entity.
fn element(st: &mut Step, name: &str, inst: &Instance, suspended: bool, part_pl: usize, ids: &Shared, shift: DVec3) -> Option<usize> {
    let (ent, ptype, otype) = entity(&inst.class, suspended)?;
    let b = &inst.obb;
    let (c, up, xa) = (DVec3::from_array(b.center), DVec3::from_array(b.axes[2]), DVec3::from_array(b.axes[0]));
    let bottom = c - up * (b.extents[2] / 2.0) - shift;
    let pl = st.placement(Some(part_pl), bottom, up, xa);
    let (l, w, h) = (b.extents[0].max(MIN_SIZE_M), b.extents[1].max(MIN_SIZE_M), b.extents[2].max(MIN_SIZE_M));
    let prof = st.add(format!("IFCRECTANGLEPROFILEDEF(.AREA.,$,#{},{},{})", ids.profile_origin, r(l), r(w)));
    let solid = st.add(format!("IFCEXTRUDEDAREASOLID(#{prof},#{},#{},{})", ids.identity, ids.z, r(h)));
    let rep = st.add(format!("IFCSHAPEREPRESENTATION(#{},'Body','SweptSolid',(#{solid}))", ids.body));
    let shape = st.add(format!("IFCPRODUCTDEFINITIONSHAPE($,$,(#{rep}))"));
    let otype = otype.map_or("$".to_string(), s);
    let e = st.add(format!(
        "{ent}('{}',$,{},{},{otype},#{pl},#{shape},{},.{ptype}.)",
        guid(&format!("element {name} {} {} {}", inst.id, inst.class, inst.points)),
        s(&inst.id),
        s(&format!("{} {}", inst.class, inst.id)),
        s(&inst.id)
    ));
    let d = &inst.dimensions;
    let mut q: Vec<usize> = [("Length", d.length), ("Width", d.width), ("Height", d.height)]
        .iter()
        .map(|(n, v)| st.add(format!("IFCQUANTITYLENGTH('{n}',$,$,{},$)", r(*v))))
        .collect();
    q.push(st.add(format!("IFCQUANTITYCOUNT('PointCount',$,$,{},$)", inst.points)));
    let list = q.iter().map(|e| format!("#{e}")).collect::<Vec<_>>().join(",");
    let eq = st.add(format!("IFCELEMENTQUANTITY('{}',$,'Qto_bridgeseg',$,$,({list}))", guid(&format!("qto {name} {} {}", inst.id, inst.points))));
    st.add(format!("IFCRELDEFINESBYPROPERTIES('{}',$,$,$,(#{e}),#{eq})", guid(&format!("rel qto {name} {} {}", inst.id, inst.points))));
    Some(e)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn guids_are_22_characters_of_the_ifc_alphabet_and_differ() {
        let (a, b) = (guid("element P1.1"), guid("element P1.2"));
        assert_eq!(a.len(), 22);
        assert!(a.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '$'));
        // The first character holds 2 bits.
        assert!("0123".contains(a.chars().next().unwrap()));
        assert_ne!(a, b);
        assert_eq!(a, guid("element P1.1"));
    }

    fn instance(id: &str, class: &str) -> Instance {
        Instance {
            id: id.into(),
            class: class.into(),
            label: 0,
            points: 100,
            centroid: [0.0; 3],
            obb: super::super::Obb { center: [1.0, 2.0, 3.0], axes: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], extents: [4.0, 0.0, 2.0] },
            dimensions: super::super::Dimensions { length: 4.0, width: 0.0, height: 2.0 },
            station: [0.0, 4.0],
            side: None,
            group: None,
            touches: Vec::new(),
            on: Vec::new(),
        }
    }

    fn inventory(instances: Vec<Instance>) -> Inventory {
        Inventory {
            points: 0,
            units: "metres".into(),
            coordinates: String::new(),
            crs: None,
            gap: 0.5,
            classes: Vec::new(),
            pier_lines: Vec::new(),
            instances,
            unassigned: Default::default(),
        }
    }

    #[test]
    fn the_bridge_type_and_cable_type_follow_the_members_found() {
        let stayed = write(&inventory(vec![instance("T1", "tower"), instance("CL1", "cable"), instance("S1", "deck")]), "x", DVec3::ZERO);
        assert!(stayed.contains(".CABLE_STAYED.)") && stayed.contains(".STAY_CABLE.)"), "{stayed}");
        let suspended = write(&inventory(vec![instance("T1", "tower"), instance("CL1", "cable"), instance("HL1", "suspender")]), "x", DVec3::ZERO);
        assert!(suspended.contains(".SUSPENSION.)") && suspended.contains(".SUSPENSION_CABLE.)") && suspended.contains(".SUSPENDER.)"));
        let girder = write(&inventory(vec![instance("S1", "deck")]), "x", DVec3::ZERO);
        assert!(girder.contains(".GIRDER.)") && girder.contains("'DECK_SPAN'"));
        // A flat box (width 0) is written 1 mm wide: IFC sizes must be positive.
        assert!(girder.contains("IFCRECTANGLEPROFILEDEF(.AREA.,$,") && girder.contains(",4.000000,0.001000)"), "{girder}");
        // Without a CRS, placements are the scan's coordinates: the box's bottom centre.
        assert!(girder.contains("IFCCARTESIANPOINT((1.000000,2.000000,2.000000))"));
    }

    #[test]
    fn step_strings_and_reals_are_escaped() {
        assert_eq!(s("it's C:\\x é"), "'it''s C:\\\\x _'");
        assert_eq!(r(2.0), "2.000000");
        assert_eq!(r(-0.5), "-0.500000");
    }
}
