//! Hot-path geometry queries (camera ray fans, clearance), through the BVH of `World` and,
//! for comparison, through a linear scan over the same parry shapes. The comparison backs the
//! choice, stated in `World`'s docs, of one BVH code path for every map size.
//!
//! Run with `cargo bench -p locus-worlds --bench queries`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use locus_worlds::{StaticShape, World};
use parry2d_f64::math::{Pose, Vector};
use parry2d_f64::query::Ray;
use parry2d_f64::shape::{Ball, ConvexPolygon, Cuboid, Shape};

/// The world's solids as parry shapes in a flat list, for the linear-scan baseline.
fn linear_shapes(world: &World) -> Vec<(Box<dyn Shape>, Pose)> {
    world
        .static_shapes()
        .into_iter()
        .filter_map(|s| -> Option<(Box<dyn Shape>, Pose)> {
            Some(match s {
                StaticShape::Box { center, half_extents, angle_rad } => (
                    Box::new(Cuboid::new(Vector::new(half_extents[0], half_extents[1]))),
                    Pose::new(Vector::new(center[0], center[1]), angle_rad),
                ),
                StaticShape::Circle { center, radius_m } => {
                    (Box::new(Ball::new(radius_m)), Pose::from_translation(Vector::new(center[0], center[1])))
                }
                StaticShape::ConvexPolygon { points } => (
                    Box::new(ConvexPolygon::from_convex_polyline(
                        points.iter().map(|p| Vector::new(p[0], p[1])).collect(),
                    )?),
                    Pose::IDENTITY,
                ),
            })
        })
        .collect()
}

/// 64 directions of a camera/RGB-D fan.
fn fan() -> Vec<[f64; 2]> {
    (0..64)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / 64.0;
            [a.cos(), a.sin()]
        })
        .collect()
}

fn bench_world(c: &mut Criterion, name: &str, origin: [f64; 2]) {
    let world = World::builtin(name).unwrap();
    let shapes = linear_shapes(&world);
    let dirs = fan();
    let mut g = c.benchmark_group(format!("{name} ({} solids)", shapes.len()));
    g.bench_function("ray fan x64 / bvh", |b| {
        b.iter(|| {
            dirs.iter().filter_map(|d| world.ray_cast(black_box(origin), *d, 30.0)).map(|h| h.distance_m).sum::<f64>()
        })
    });
    g.bench_function("ray fan x64 / linear", |b| {
        b.iter(|| {
            let o = Vector::new(black_box(origin)[0], origin[1]);
            dirs.iter()
                .filter_map(|d| {
                    let ray = Ray::new(o, Vector::new(d[0], d[1]));
                    shapes.iter().filter_map(|(s, p)| s.cast_ray(p, &ray, 30.0, true)).min_by(f64::total_cmp)
                })
                .sum::<f64>()
        })
    });
    g.bench_function("clearance / bvh", |b| b.iter(|| world.clearance(black_box(origin))));
    g.bench_function("clearance / linear", |b| {
        b.iter(|| {
            let o = Vector::new(black_box(origin)[0], origin[1]);
            shapes.iter().map(|(s, p)| s.distance_to_point(p, o, true)).fold(f64::INFINITY, f64::min)
        })
    });
    g.bench_function("line_of_sight / bvh", |b| {
        b.iter(|| world.line_of_sight(black_box(origin), [origin[0] + 5.0, origin[1] + 3.0]))
    });
    g.finish();
}

fn queries(c: &mut Criterion) {
    bench_world(c, "uwb_arena", [-4.5, -1.8]);
    bench_world(c, "floor", [30.0, 11.25]);
}

criterion_group!(benches, queries);
criterion_main!(benches);
