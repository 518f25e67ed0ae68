"""The generation wing: EDGE's sampler, the mixing methods, timelines and clip continuation."""
