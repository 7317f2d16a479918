//! The underside view (`views.underside`) on synthetic scans: on a beam bridge it sees the
//! deck's underside, which no camera above the horizon sees, and no ground; on a suspension
//! bridge, whose coverage-planned views already see every point, it steps aside.

use pipeline::labels::{Label, DECK};
use pipeline::params::Params;
use pipeline::progress::Silent;
use pipeline::run::{multiview, Multiview};
use pipeline::views::Coverage;
use synth::{generate, BridgeKind, SynthParams};

fn views(cloud: &pipeline::cloud::PointCloud, underside: bool) -> Multiview {
    let mut params = Params::default();
    params.views.width = 512;
    params.views.height = 384;
    params.views.underside = underside;
    multiview(cloud, &params, &Silent).unwrap()
}

#[test]
fn the_underside_view_sees_the_deck_bottom_that_no_other_view_sees_and_no_ground() {
    let cloud = generate(&SynthParams { points: 200_000, seed: 11, ..Default::default() }, &Silent);
    let labels: Vec<Label> = cloud.labels_from("label").unwrap();
    let (off, on) = (views(&cloud, false), views(&cloud, true));
    let (c_off, c_on) = (Coverage::of_views(cloud.len(), &off.views), Coverage::of_views(cloud.len(), &on.views));
    eprintln!("seen by no view: {:.2} % without the underside view, {:.2} % with it", 100.0 * c_off.none, 100.0 * c_on.none);
    // The same views, then the underside one.
    assert_eq!(on.views.len(), off.views.len() + 1);
    assert_eq!(on.selection.order[..off.selection.order.len()], off.selection.order[..]);
    let c = on.candidates.last().unwrap();
    assert!(c.underside && c.selected && c.rate.is_nan(), "{c:?}");
    assert_eq!(on.selection.order.last(), Some(&c.index));
    assert!(c.camera.position.z < on.frame.center.z + on.frame.box_lo.z, "the camera is below the structure");
    assert!(c_off.none > 0.03, "the beam has an unseen underside: {:.3}", c_off.none);
    assert!(c_on.none < c_off.none / 3.0, "{:.3} -> {:.3}", c_off.none, c_on.none);

    // It votes only where no other view does, and there on the deck, never on the ground
    // (z = 0 in the generator) it does not render.
    let under = on.views.last().unwrap();
    let mut deck = 0;
    for i in under.visible.iter() {
        let i = i as usize;
        assert!(off.views.iter().all(|v| !v.visible.contains(i)), "point {i} is seen by another view");
        assert!(cloud.points[i].z + cloud.origin.z as f32 > 0.5, "point {i} at {} is on the ground", cloud.points[i]);
        deck += (labels[i] == DECK) as usize;
    }
    let share = deck as f64 / under.visible.len() as f64;
    assert!(share > 0.9, "deck share of the underside view's points {share:.3}");
}

#[test]
fn on_a_bridge_every_view_already_sees_the_underside_view_steps_aside() {
    let cloud = generate(&SynthParams { kind: BridgeKind::Suspension, points: 100_000, seed: 1, ..Default::default() }, &Silent);
    let (off, on) = (views(&cloud, false), views(&cloud, true));
    assert_eq!(on.views.len(), off.views.len());
    assert_eq!(on.selection.order, off.selection.order);
    let c = on.candidates.last().unwrap();
    assert!(c.underside && !c.selected, "{c:?}");
    assert!(c.reason.contains("not kept"), "{}", c.reason);
}
