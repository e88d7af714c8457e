"""HyperNEAT (paper Table 4): a CPPN evolved with neat-python, queried at each weight's 6-D coordinate.

The CPPN maps a weight's (source x, y, z, target x, y, z) substrate coordinate (`Topology.weight_coordinates`)
to a value v in [-1, 1], read as the unit-cube point (v + 1) / 2. Genomes, their mutation and crossover and the
feed-forward networks are neat-python's (settings in `neat_config.ini`); the generation step is the paper's:
population 20, the best genome kept, every other child from a tournament of size 4 - a mutated copy of the
winner with probability 0.8, else a crossover of two winners. Activations: tanh, signed step, signed Gauss,
sine and linear; no recurrent links. There is no speciation: Table 4's settings do not name any, and with
20 genomes species would hold a handful each.
"""

from __future__ import annotations

import math
import random
import tempfile
from importlib import resources
from pathlib import Path

import neat
import numpy as np

from .base import GlobalRandomState, Learner


def signed_step(z: float) -> float:
    return 1.0 if z > 0.0 else -1.0


def signed_gauss(z: float) -> float:
    return 2.0 * math.exp(-5.0 * max(-3.4, min(3.4, z)) ** 2) - 1.0


def neat_config(population: int) -> neat.Config:
    text = resources.files(__package__).joinpath("neat_config.ini").read_text()
    text = text.replace("pop_size              = 20", f"pop_size              = {population}")
    with tempfile.TemporaryDirectory() as folder:  # neat.Config reads only from a file
        path = Path(folder) / "neat.ini"
        path.write_text(text)
        config = neat.Config(
            neat.DefaultGenome, neat.DefaultReproduction, neat.DefaultSpeciesSet, neat.DefaultStagnation, str(path)
        )
    config.genome_config.add_activation("signed_step", signed_step)
    config.genome_config.add_activation("signed_gauss", signed_gauss)
    return config


class HyperNeat(Learner):
    name = "hyperneat"

    def __init__(
        self,
        dim: int,
        seed: int,
        coordinates: list[tuple[float, ...]],  # each weight's substrate coordinates
        population: int = 20,  # genomes per generation (Table 3)
        tournament_size: int = 4,  # parents chosen by tournaments of this many
        mutation_probability: float = 0.8,  # a child: a mutated copy of one winner, else a crossover of two
        elitism: int = 1,  # the best genomes kept unchanged
    ) -> None:
        super().__init__(dim, seed)
        if len(coordinates) != dim:
            raise ValueError(f"hyperneat: {len(coordinates)} weight coordinates for {dim} weights")
        self.coordinates = [tuple(float(v) for v in c) for c in coordinates]
        self.tournament_size, self.mutation_probability, self.elitism = tournament_size, mutation_probability, elitism
        self.config = neat_config(population)
        self.random = GlobalRandomState(seed)
        with self.random.active():
            self.reproduction = neat.DefaultReproduction(
                self.config.reproduction_config, neat.reporting.ReporterSet(), None
            )
            self.genomes = self.reproduction.create_new(self.config.genome_type, self.config.genome_config, population)
        self.generation = 0

    @property
    def batch_size(self) -> int:
        return len(self.genomes)

    def ask(self) -> np.ndarray:
        points = []
        for genome in self.genomes.values():
            network = neat.nn.FeedForwardNetwork.create(genome, self.config)
            values = np.array([network.activate(c)[0] for c in self.coordinates])
            points.append((np.clip(np.nan_to_num(values), -1.0, 1.0) + 1.0) / 2.0)
        return np.array(points)

    def tell(self, points: np.ndarray, values: np.ndarray) -> None:
        for genome, value in zip(self.genomes.values(), values):
            genome.fitness = float(value)
        with self.random.active():
            self.genomes = self._next_generation()
        self.generation += 1

    def _tournament(self, ranked: list) -> neat.DefaultGenome:
        entrants = [random.choice(ranked) for _ in range(self.tournament_size)]
        return min(entrants, key=ranked.index)

    def _next_generation(self) -> dict:
        genome_config = self.config.genome_config
        genome_config.innovation_tracker = self.reproduction.innovation_tracker
        self.reproduction.innovation_tracker.reset_generation()
        ranked = sorted(self.genomes.values(), key=lambda g: (-g.fitness, g.key))
        children = {g.key: g for g in ranked[: self.elitism]}
        while len(children) < len(self.genomes):
            child = self.config.genome_type(next(self.reproduction.genome_indexer))
            first = self._tournament(ranked)
            if random.random() < self.mutation_probability:
                child.configure_crossover(first, first, genome_config)  # a copy of the winner
                child.mutate(genome_config)
            else:
                child.configure_crossover(first, self._tournament(ranked), genome_config)
            children[child.key] = child
        return children
